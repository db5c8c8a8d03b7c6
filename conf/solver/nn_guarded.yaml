# The guarded network: after each forward pass the relative residual is measured (one stencil
# pass); a step above max_residual is corrected by PCG iterations started from the network's
# pressure until it meets the bound, and counted (metrics column nn_corrections).
# 0.1 is the loosest bound of {0.5, 0.3, 0.2, 0.1} whose dam_obstacles volume drift stays
# within PCG's + 2% (README, "Run time against error").
defaults:
  - nn
  - _self_

fallback: correct
max_residual: 0.1
