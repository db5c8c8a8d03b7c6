# Jacobi iteration: to tol, or a fixed count (tol: null, max_iters: N).
name: jacobi
tol: 1.0e-4
max_iters: 2000
check_every: 10      # residual is measured every N sweeps
omega: 1.0           # weighting (1 = plain Jacobi; < 1 for closed tanks, where the
                     # checkerboard mode of a pure-Neumann grid stalls plain Jacobi)
warm_start: false
warmup_frames: 0     # the first N frames solved by PCG (as the network's are), e.g. to compare a few sweeps per step with it
