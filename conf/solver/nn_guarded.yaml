# The guarded network: after each forward pass the relative residual is measured (one stencil
# pass); a step above max_residual is corrected by PCG iterations started from the network's
# pressure until it meets the bound, and counted (metrics column nn_corrections).
# Default 0.1: on the committed Pareto run (docs/figures/pareto.md, dam_obstacles R=48, 200
# frames) its volume curve stays within 1.1% of PCG at 1e-8 (bound 0.5: 4.8%, 0.2: 1.5%,
# 0.05: 1.0%), so tighter bounds buy little more; its drift is 3.3% against PCG's 3.6%.
defaults:
  - nn
  - _self_

fallback: correct
max_residual: 0.1
