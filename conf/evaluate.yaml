# neuroflip-evaluate: one scene, several solvers, the same initial state; curves and renders.
#   neuroflip-evaluate scene=ball_hits_surface 'solvers=[pcg,nn,w0:path/to/w0.ckpt]'
defaults:
  - scene: ball_hits_surface
  - sim: default
  - _self_

solvers: [pcg, nn]     # pcg | warm_pcg | jacobi | gauss_seidel | nn (the shipped network) |
                       # guarded[@PATH] | hybrid[@PATH] | PATH.ckpt,
                       # each optionally as LABEL:SPEC
resolution: null
frames: null
scale: 1               # the scene k times larger (domain and every shape): fixed-dx expansion
render_frames: []      # frames rendered for every solver (and put side by side)
render_width: 640      # each tile of renders.png (the simulator's renders, neuroflip-simulate's look)
render_height: 360
render_smoothing: 1.0  # Gaussian over the level set, cells (output only): output.render_smoothing
nn:                    # options of every network solver (see conf/solver/nn.yaml)
  warmup_frames: 8
  max_residual: 10.0
  fallback: error
  guard_bound: null     # max_residual of `guarded` entries; null = conf/solver/nn_guarded.yaml
  device: cpu
  threads: null
  chunk: 16384
  precision: fp32
  mass_fix: false      # see conf/solver/nn.yaml
tensorboard: true
threads: null
progress: true

hydra:
  run:
    dir: outputs/evaluate/${scene.name}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
