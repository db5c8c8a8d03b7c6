# @package _global_
# Fig. 5: L_p only against L_p + L_d, beta2*, ReLU.   neuroflip-train -m experiment=loss_ablation
defaults:
  - override /features: beta2
hydra:
  sweeper:
    params:
      loss.w: 0,1
