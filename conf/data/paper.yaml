path: data/paper_shard*.h5
batch_frames: 1
num_workers: 2
stats_frames: 400
p_prev_noise: 0.0
train_sims: null              # the first N training simulations, families in turn (a data-scale curve); null = all
