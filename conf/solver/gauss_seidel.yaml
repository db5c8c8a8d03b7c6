# Red-black Gauss-Seidel: to tol, or a fixed count (tol: null, max_iters: N).
name: gauss_seidel
tol: 1.0e-4
max_iters: 2000
check_every: 10
omega: 1.0           # over-relaxation (1 = plain Gauss-Seidel)
warm_start: false
warmup_frames: 0     # the first N frames solved by PCG (as the network's are), e.g. to compare a few sweeps per step with it
