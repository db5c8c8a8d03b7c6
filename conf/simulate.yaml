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

output:               # every output: frames K, 2K, ... (the state at the end of each)
  frames_every: 0     # write frames.h5 every K frames (0 = off)
  render_every: 20    # PNG render of the surface every K frames (0 = off)
  render_width: 960
  render_height: 540
  render_smoothing: ${output.mesh_smoothing}   # Gaussian over the level set, cells (output only)
  meshes_every: 0     # meshes/frame_NNNNNN.ply of the liquid every K frames (0 = off), obstacles once
  mesh_format: ply    # ply or obj
  mesh_smoothing: 1.0 # Gaussian over the level set before meshing, cells (0 = off; output only)
  mesh_upsample: 1    # marching cubes at k samples per cell (trilinear level set)

hydra:
  run:
    dir: outputs/simulate/${scene.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/simulate/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
