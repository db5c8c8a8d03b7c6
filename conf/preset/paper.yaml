# The paper's Sec. 5.1: 7 simulations per family, 900 frames, every 8th frame, at 80^3;
# 5 for training (here 4 train + 1 validation, for best-checkpoint selection), 2 for test.
name: paper
families: [free_fall, dam_break]
resolution: 80
frames: 900
every: 8
fps: 60
splits: {train: 4, val: 1, test: 2}
substeps: last   # last: the last substep of every k-th frame (the paper); all: every substep of it
