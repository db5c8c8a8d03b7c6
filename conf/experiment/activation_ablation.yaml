# @package _global_
# Sec. 5.2: a linear network against ReLU, beta2*, w = 1.
#   neuroflip-train -m experiment=activation_ablation
defaults:
  - override /features: beta2
hydra:
  sweeper:
    params:
      model.activation: relu,linear
