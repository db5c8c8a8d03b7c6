# @package _global_
# Figs. 6-7: beta1* against beta2* (and the smoke-style beta), w = 1, ReLU.
#   neuroflip-train -m experiment=feature_ablation
loss:
  w: 1.0
hydra:
  sweeper:
    params:
      features: beta,beta1,beta2
