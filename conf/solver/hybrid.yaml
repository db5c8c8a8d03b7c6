# The network's pressure as PCG's initial guess, then PCG to tol (or `iters` iterations).
name: hybrid
checkpoint: null      # null = the shipped network
tol: 1.0e-5
iters: null
warmup_frames: 8
device: cpu
threads: null
chunk: 32768
