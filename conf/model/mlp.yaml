# The paper's network: input = feature dim, 4 hidden layers of 2x input width, 1 output.
activation: relu     # relu (paper), linear (the paper's ablation), tanh, gelu, silu, elu, leaky_relu
layers: 4
width_mult: 2
lr: 1.0e-3           # Adam
weight_decay: 0.0
units: p_hat         # p_hat (the paper), gravity (pressure-like inputs and the target / (g dt^2 / dx)) or frame (/ the frame's rms d_hat); learn/units.py
lr_schedule: constant  # constant or cosine (lr -> lr * lr_min_ratio over max_epochs)
lr_min_ratio: 0.01
target: p           # p (the paper: the layers predict p_hat), delta (they predict p - p_prev, added back to p_prev) or local
                     # (with features=beta2r: the change from the residual's shape, times its local scale; learn/model.py)
