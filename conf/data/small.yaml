path: data/small_shard*.h5   # index file(s) or a glob; several read as one dataset
batch_frames: 1              # whole frames per batch (L_d needs every neighbour)
num_workers: 0               # DataLoader worker processes (each opens its own HDF5 handles);
                             # 0 = in the training process: on this 2-core machine a worker slows
                             # the training process itself, 267 k samples/s in-process against
                             # 189 k with one (beta2*, 2026-12-17, README "Training")
stats_frames: 200            # training frames used for the normalisation statistics
p_prev_noise: 0.0            # training split: Gaussian noise on p_prev, share of the frame's rms p
p_prev_noise_of: p           # p: the share is of the frame's rms p; change: of its rms p - p_prev
train_sims: null              # the first N training simulations, families in turn (a data-scale curve); null = all
