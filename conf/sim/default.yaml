# Numerical settings of the FLIP step.
cfl: 1.0             # substep dt <= cfl * dx / (max particle speed + sqrt(5 dx g))
flip_ratio: 0.95     # 1 = pure FLIP, 0 = pure PIC
max_substeps: 32     # a frame that needs more stops the run (CFL not met)
band: 5.0            # level-set narrow band, cells
gravity: 9.81        # m/s^2, along -y
rho: 1000.0          # kg/m^3
seed: 0              # particle jitter
active_region: true  # grid kernels over the liquid's bounding box only (debug: false)
fluid_only: true     # classical solvers over FLUID cells only (debug: false = every cell of the box)
free_surface: cell   # cell: p = 0 at AIR cells' centres; ghost: p = 0 where phi crosses 0 (ghost fluid)
volume_correction: false  # rest-density source in d_hat: overfull cells push apart, underfull interior ones pull together
volume_stiffness: 0.5      # share of each cell's volume error (f - 1) corrected per step, in [0, 1]
jitter: 1.0          # particle seeding: random offset within the sub-cell, 1 = anywhere .. 0 = at its centre
