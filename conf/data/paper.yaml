path: data/paper_shard*.h5
batch_frames: 1
num_workers: 2
stats_frames: 400
p_prev_noise: 0.0
p_prev_noise_of: p           # p: the share is of the frame's rms p; change: of its rms p - p_prev
train_sims: null              # the first N training simulations, families in turn (a data-scale curve); null = all
