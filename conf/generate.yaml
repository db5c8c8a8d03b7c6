# neuroflip-generate: PCG-solved frame records of randomized scenes, as HDF5.
#   neuroflip-generate preset=small
#   neuroflip-generate -m preset=small shard=0,1 hydra/launcher=neuroflip_joblib
defaults:
  - preset: small
  - sim: default
  - _self_

output: data/${preset.name}_shard${shard}.h5   # the index file; simulations beside it
overwrite: false     # replace an existing dataset made with another config
shard: 0             # shard s simulates seeds seed_base + 1000 s + i
seed_base: 0
tolerance: 1.0e-5    # PCG relative residual of every stored target
max_iters: 5000
threads: null
progress: true
driver:              # what advances the simulations (the targets are always PCG's, at tolerance)
  name: pcg          # pcg (the paper), or nn: the network below in the loop (DAgger data)
  checkpoint: null   # nn: the driving network
  warmup_frames: 8
  max_residual: 10.0 # nn: a prediction beyond this stops that simulation (its frames so far kept)
  mass_fix: false
  max_courant: null  # nn: a prediction changing a face velocity by more than this many cells
                     # per step (PCG's stay below 1) is a failure like max_residual's; null: off
  fallback: error    # nn: error (a prediction beyond max_residual stops that simulation) or pcg
                     # (that step is PCG's and the simulation goes on: the states stay near the
                     # network's own without leaving the rails; DAgger's mixed policy)

hydra:
  run:
    dir: outputs/generate/${preset.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/generate/${preset.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: shard${shard}
  job:
    chdir: false
