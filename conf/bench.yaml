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

table1:              # neuroflip-bench task=table1: the paper's Table 1
  scenes: [dam_obstacles, two_balls, pour_steps]
  resolutions: [32, 48, 64]
  solvers: [pcg, jacobi, gauss_seidel, nn]
  warmup_frames: 10  # past the NN's 8 PCG frames
  frames: 10

nn_speed:            # neuroflip-bench task=nn_speed: NN against cold PCG on identical systems
  resolutions: [48, 80, 160]
  warmup_frames: 12
  systems: 3
  network: nn        # nn = the shipped network, or a .ckpt path

nn:                  # options of network solvers here (see conf/solver/nn.yaml)
  warmup_frames: 8
  max_residual: 10.0
  fallback: error
  guard_bound: null     # max_residual of `guarded` entries; null = conf/solver/nn_guarded.yaml
  device: cpu
  threads: null
  chunk: 16384

restrictions:        # neuroflip-bench task=restrictions: sim.active_region on against off
  scenes: [two_balls, flood_city, hydrostatic]
  resolution: 64
  warmup_frames: 10
  frames: 10
