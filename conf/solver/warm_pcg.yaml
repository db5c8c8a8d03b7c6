# PCG started from the previous step's pressure: the honest baseline a network must beat.
name: warm_pcg
tol: 1.0e-5
max_iters: 2000
