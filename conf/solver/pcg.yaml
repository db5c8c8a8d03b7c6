# MIC(0)-preconditioned conjugate gradient (the ground truth).
name: pcg
tol: 1.0e-5          # relative residual ||d - Lp|| / ||d||
max_iters: 2000
warm_start: false    # start from the previous step's pressure (off, as in the paper)
