# The network in the loop (the paper's Algorithm 2). checkpoint: null = the shipped network.
name: nn
checkpoint: null
warmup_frames: 8      # K: the first frames are solved by PCG to initialise pressure
device: cpu           # cuda when a GPU is present
threads: null         # torch threads; null = torch's default
max_residual: 10.0    # a prediction with a larger relative residual (or NaN) is a failure...
max_courant: null     # ...and so is one changing a face velocity by more than this many cells per step (null: off)
fallback: error       # ...that stops the run (error) or is re-solved by PCG and counted (pcg)
pcg_tol: 1.0e-5
iterations: 1        # forward passes per step, each reading the last one's pressure as p_prev (1 = the paper)
chunk: 32768         # cells per forward block (keeps activations in cache)
fused_inputs: true   # a model.target=local network reads its 21 inputs in one kernel; false: through
                     # the 36 beta2r features, to_units and local_inputs (the previous path, same values)
fused_forward: true  # ...and, on the numba engine, builds them block by block inside the forward
                     # kernel (no (n, 21) inputs written; false: the two kernels, the same numbers)
engine: auto         # the forward pass: numba (one blocked kernel, fp32 on the CPU), torch, or auto (numba where it runs)
precision: fp32      # bf16: the linear layers in bf16 where the CPU has it natively (AMX, AVX512-BF16)
mass_fix: false      # each AIR-touching region's summed residual made zero after the forward pass:
                     # true (= shift: one constant per region) or surface (each surface cell alike)
