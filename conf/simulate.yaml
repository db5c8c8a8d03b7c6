# neuroflip-simulate: run one scene with one pressure solver.
#   neuroflip-simulate scene=drop resolution=48 frames=120 solver=jacobi solver.max_iters=500
defaults:
  - scene: dam_break
  - solver: pcg
  - sim: default
  - _self_

resolution: null      # cells along the longest axis; overrides scene.resolution
frames: null          # overrides scene.frames
scale: 1              # the scene k times larger (domain and every shape)
threads: null         # numba threads; null = all cores
progress: true        # progress bar with frames/s and ETA

output:
  frames_every: 0     # write frames.h5 every K frames (0 = off)
  render_every: 20    # PNG render of the surface every K frames (0 = off)
  render_width: 480
  render_height: 320

hydra:
  run:
    dir: outputs/simulate/${scene.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/simulate/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
