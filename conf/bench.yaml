# neuroflip-bench: the simulator's speed figures (issue: the solve must be the bottleneck).
#   neuroflip-bench                      # dam_break at R = 32, 64, 80
#   neuroflip-bench resolutions=[48] frames=10
defaults:
  - scene: dam_break
  - solver: pcg
  - sim: default
  - _self_

task: sim
resolutions: [32, 64, 80]
warmup_frames: 30    # let the dam collapse first (and compile everything)
frames: 20           # frames measured per resolution
peer_systems: 3      # Poisson systems exported from the measured frames for scipy / pyamg
peer_repeats: 3      # timings are the median of this many solves
thread_counts: [1, 2]
resolution: null
threads: null
progress: false

hydra:
  run:
    dir: outputs/bench/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
