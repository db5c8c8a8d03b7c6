# neuroflip-train: fit the per-cell pressure network on frame records.
#   neuroflip-train features=beta2 loss.w=1 model.activation=relu data.path='data/small_shard*.h5'
#   neuroflip-train -m features=beta,beta1,beta2 loss.w=0,0.1,1,10 model.activation=relu,linear
defaults:
  - features: beta2
  - model: mlp
  - loss: default
  - data: small
  - trainer: cpu
  - logger: tensorboard
  - callbacks: default
  - experiment: null
  - _self_

run_dir: ${hydra:runtime.output_dir}   # checkpoints/, tb/ and metrics.json go here
seed: 0
threads: null        # torch intra-op threads; null = torch's default
test: true           # evaluate the best checkpoint on the test split after fitting
ckpt_path: null      # resume from a checkpoint (its feature variant must match)

hydra:
  run:
    dir: outputs/train/${features.name}_w${loss.w}_${model.activation}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/train/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${features.name}_w${loss.w}_${model.activation}
  job:
    chdir: false
