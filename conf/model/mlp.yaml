# The paper's network: input = feature dim, 4 hidden layers of 2x input width, 1 output.
activation: relu     # relu (paper), linear (the paper's ablation), tanh, gelu, silu, elu, leaky_relu
layers: 4
width_mult: 2
lr: 1.0e-3           # Adam
weight_decay: 0.0
