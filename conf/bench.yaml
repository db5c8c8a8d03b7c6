# neuroflip-bench: the simulator's speed and accuracy figures, one task per run.
#   neuroflip-bench                      # task=sim: per-stage ms, PCG vs peers (dam_break R=32,64,80)
#   neuroflip-bench resolutions=[48] frames=10
#   neuroflip-bench task=table1          # the paper's Table 1: ms per frame per solver
#   neuroflip-bench task=nn_speed        # the network against cold PCG on identical systems
#   neuroflip-bench task=pareto          # run time against error for every solver setting
#   neuroflip-bench task=stress          # long runs and odd scenes, judged (exit 1 on a failure)
#   neuroflip-bench task=restrictions    # what the active region and FLUID-only solve buy
#   neuroflip-bench task=free_surface    # cell vs ghost-fluid surface: standing waves, rest
#   neuroflip-bench task=volume          # the volume correction off and on: volume, energy, front
#   neuroflip-bench task=loop            # networks in the loop on issue 13's scenes, vs PCG
#   neuroflip-bench task=outputs         # what renders, meshes and videos cost per frame
defaults:
  - scene: dam_break
  - solver: pcg
  - sim: default
  - _self_

task: sim
resolutions: [32, 64, 80]
warmup_frames: 30    # let the dam collapse first (and compile everything)
frames: 20           # frames measured per resolution
rounds: 3            # task=sim: those frames run this many times from a fresh start, each frame
                     # counting its fastest round (its least step time, with that round's
                     # stages), as nn_speed.step_rounds; 1: one run (before 2026-12-24)
peer_systems: 3      # Poisson systems exported from the measured frames for scipy / pyamg
peer_repeats: 3      # timings are the median of this many solves
thread_counts: [1, 2]
compare_kernels: true  # task=sim also times the reference kernels (sim.kernels=reference)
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
  step_resolutions: [80]   # the whole step with the network against the step with PCG here
  step_frames: 10          # frames measured after the network's warm-up + 2, PCG's and the
                           # network's frames alternating (the shipped network runs the
                           # R = 80 dam break past frame 25; earlier ones blew up at 17)
  step_rounds: 3           # those frames run this many times from a fresh start; each frame
                           # counts its fastest round (the ratio: of the totals over the frames)
  network: nn        # nn = the shipped network, or a .ckpt path

nn:                  # options of network solvers here (see conf/solver/nn.yaml)
  warmup_frames: 8
  max_residual: 10.0
  fallback: error
  guard_bound: null     # max_residual of `guarded` entries; null = conf/solver/nn_guarded.yaml
  device: cpu
  threads: null
  chunk: 32768
  precision: fp32
  mass_fix: false      # see conf/solver/nn.yaml

restrictions:        # neuroflip-bench task=restrictions: sim.active_region on against off
  scenes: [two_balls, flood_city, hydrostatic]
  resolution: 64
  warmup_frames: 10
  frames: 10

pareto:              # neuroflip-bench task=pareto: run time against error for every solver
  scene: dam_obstacles
  resolution: 32
  warmup_frames: 12  # past the networks' 8 PCG frames
  systems: 4         # identical systems, one every `every` frames after the warm-up
  every: 5
  repeats: 3         # solve times on identical systems: the fastest of this many solves
  capture_tol: 1.0e-5  # PCG of the run that captures the systems
  reference_tol: 1.0e-8
  pcg_tols: [1.0e-1, 1.0e-2, 1.0e-3, 1.0e-4, 1.0e-5, 1.0e-6]   # cold and warm-started
  jacobi_iters: [10, 50, 200, 1000]
  gs_iters: [10, 50, 200, 500]
  networks: [nn]     # nn = the shipped network, or LABEL:PATH.ckpt; the first is also dialled:
  guard_bounds: [0.5, 0.2, 0.1, 0.05]   # guarded NN (PCG correction to the bound)
  hybrid_iters: [1, 2, 4, 8]            # the network's guess then k PCG iterations
  hybrid_tols: [1.0e-5]                 # ... or PCG to a tolerance
  peer_tols: [1.0e-3, 1.0e-5]           # scipy CG and pyamg SA-CG
  loop: true         # also run every setting in the loop for (c) volume drift
  loop_frames: 120
  tensorboard: true
  figures_dir: null  # e.g. docs/figures: copy pareto.md/csv and the plots there
  replot: null       # PATH/pareto.json: redraw that run's plots and tables, measure nothing

stress:              # neuroflip-bench task=stress: long runs and odd scenes (neuroflip/bench/stress.py)
  cases: []          # [] = all; or names, e.g. [tank_pcg, closed_full_tank]
  families: 100      # randomized scenes of the random_families case
  frames_scale: 1    # every case's frame count times this (0.1 for a quick look)
  figures_dir: null  # e.g. docs/figures: copy stress.md and stress_tank.png there

free_surface:        # neuroflip-bench task=free_surface: the free-surface conditions measured
  conditions:         # name: sim.* keys over the defaults, one change at a time; the last is the default system
    before: {free_surface: cell, surface_fit: linear, surface_band: 0.0, thin_sheets: false, jitter: 1.0, volume_correction: false}
    ghost_linear: {free_surface: ghost, surface_fit: linear, surface_band: 0.0, thin_sheets: false, jitter: 1.0, volume_correction: false}
    ghost_splat: {free_surface: ghost, surface_band: 0.0, thin_sheets: false, jitter: 1.0, volume_correction: false}
    ghost_band: {free_surface: ghost, thin_sheets: false, jitter: 1.0, volume_correction: false}
    ghost_band_vc: {free_surface: ghost, thin_sheets: false, jitter: 1.0}
    ghost_vc_j005: {free_surface: ghost, thin_sheets: false}
    cell: {free_surface: cell}
    ghost: {free_surface: ghost}
  resolutions: [32, 48, 64]   # conf/scene/sloshing.yaml (a 0.03 m wave: 0.96-1.92 cells)
  frames: 240        # 4 s, three periods of 1.32 s
  periods: 2         # period and damping over the first two periods
  small_wave: {resolution: 64, amplitude: 0.0078, frames: 300}   # half a cell
  rest_frames: 60    # conf/scene/hydrostatic.yaml

volume:              # neuroflip-bench task=volume: the volume correction off and on, PCG
  scenes:
    - {scene: dam_break, resolution: 64, frames: 200}
    - {scene: dam_obstacles, resolution: 48, frames: 200}
  settings:          # name: sim.* overrides
    before: {free_surface: cell, surface_fit: linear, surface_band: 0.0, thin_sheets: false, jitter: 1.0, volume_correction: false}
    uncorrected: {volume_correction: false}                # today's seeding (jitter 0.05) without the correction
    uncorrected_jitter1: {volume_correction: false, jitter: 1.0}   # the correction off, seeding jittered as before
    corrected_k05: {volume_correction: true, volume_stiffness: 0.5}
    corrected_position: {volume_correction: true, volume_mode: position}   # the particles moved by a second solve (auto's for inexact solvers)
    corrected: {volume_correction: true}                   # today's: volume_mode auto, PCG's velocity mode (the source in d_hat)

outputs:             # neuroflip-bench task=outputs: what renders, meshes and videos cost per frame
  scene: dam_obstacles
  resolution: 48
  frames: 40
  every: 1           # each output every this many frames
  repeats: 3         # the settings in turn, this many times; medians
  noise: 1.05        # the step with an output on over off: within this (timing noise)
  output: {render_width: 960, render_height: 540, mesh_format: ply, mesh_smoothing: 1.0, mesh_upsample: 1}

loop:                # neuroflip-bench task=loop: networks in the loop against PCG (issue 13)
  networks: {}       # label: checkpoint (null = the shipped network), or label: {checkpoint: ..., solver
                     # options, e.g. iterations: 2}; none given = the shipped one
  mass_fix: [false]  # each network with each setting (solver.mass_fix)
  pcg: true          # PCG on every scene too: the reference the targets compare with
  solvers: {}        # label: solver config (over conf/solver/NAME.yaml), run like the networks, e.g.
                     #   {jacobi1: {name: jacobi, tol: null, max_iters: 1, check_every: 1, warm_start: true}}
  reuse: true        # keep each run in RUN_DIR/runs/ and measure again only what changed (checkpoint, scene)
  only: null         # a subset of the scenes below by name, e.g. [dam_obstacles_off]
  test_data: null    # a dataset: every network's mean relative residual on its test split
  test_frames: 120   # (up to this many test frames, spread through it)
  scenes:            # sim: overrides of sim.* (the raw network's items: the correction off, seeding jittered as the
                     # README says belongs with it; PCG then drifts 6.7% on dam_obstacles, not 21%)
    - {name: dam_obstacles_off, scene: dam_obstacles, resolution: 48, frames: 200, sim: {volume_correction: false, jitter: 1.0}}
    - {name: ball_off, scene: ball_hits_surface, resolution: 40, frames: 80, sim: {volume_correction: false, jitter: 1.0}}
    - {name: tank_off, scene: reciprocating_tank, resolution: 40, frames: 300, sim: {volume_correction: false, jitter: 1.0}}
    - {name: dam_break_default, scene: dam_break, resolution: 64, frames: 200, sim: {}}
    - {name: dam_obstacles_on, scene: dam_obstacles, resolution: 48, frames: 200, sim: {}}
    - {name: ball_on, scene: ball_hits_surface, resolution: 40, frames: 80, sim: {}}
