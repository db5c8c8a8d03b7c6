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
kernels: fast        # the step's kernels: fast (particles sorted by cell, band-limited parallel level set) or reference (debug: the previous kernels; the same frames within round-off)
free_surface: ghost  # ghost: p = 0 where phi crosses 0 (ghost fluid); cell: p = 0 at AIR cells' centres
thin_sheets: true    # cells with 0 < f < 1/2 keep their own distance where no cell beside them is inside (sheets thinner than half a cell count)
surface_fit: splat   # phi from the particles' volume fraction: splat = the splat's profile inverted (exact for a flat surface); linear = its secant
volume_correction: true   # the rest-density correction: overfull cells push apart, underfull interior ones pull together
volume_stiffness: 1.0      # share of each cell's volume error (f - 1) corrected per step, in [0, 1]
volume_mode: auto          # what the correction changes. velocity: the source enters the pressure solve (d_hat) and the particles carry its velocity on; position: a second, separate solve moves the particles (after Kugelstadt et al. 2019), their velocities untouched, the pressure solve the velocity's alone; auto: velocity for a solver that iterates to a tolerance (PCG, hybrid, Jacobi/GS with a tol), position for any other (the network, a fixed count of sweeps: a velocity-carried correction compounds their residual and the run blows up)
volume_tol: 0.1            # position: relative residual of that solve (MIC(0)-PCG; warm-started, so what a step leaves the next one takes on: 0.1 keeps the network's volume rows of 0.01 at two thirds of the cost, 2026-12-17 evening; 0.01 before)
volume_warm_start: true    # position: that solve starts from the last step's potential (false: from zero, as before 2026-12-17)
volume_path: mid           # position: each particle moves by the displacement where the velocity's RK2 midpoint sample lies, that sample reading u + d/dt (mid: no sample more than without the correction, 2026-12-18 afternoon), or where it was when the step measured the density (start: one sample more, in G2P's pass; the default before), or along an RK2 path through it after the velocity's move (rk2: two more samples, the path before 2026-12-17 evening)
volume_every: step         # position: the second solve every substep (step), or on each frame's last substep only (frame: the frame's excess taken out at once)
overlap: auto              # the network's step: the level set's inside sweep (its inputs alone read it) on one thread beside the position solve's MIC(0) factor and first PCG pass on the other, both latency-bound (auto: with 2 numba threads; on; off: one after the other; the same frames to round-off)
jitter: 0.05         # particle seeding: random offset within the sub-cell, 1 = anywhere .. 0 = at its centre
surface_band: 2.0    # particle seeding: sub-cells within this many cells of the liquid surface sit at their centre (no jitter)
