# @package _global_
# Every variant the paper compares: 3 feature vectors x 4 loss weights x 2 activations.
#   neuroflip-train -m experiment=full_ablation hydra/launcher=neuroflip_joblib
hydra:
  sweeper:
    params:
      features: beta,beta1,beta2
      loss.w: 0,0.1,1,10
      model.activation: relu,linear
