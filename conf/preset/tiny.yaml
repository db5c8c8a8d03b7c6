# For tests: seconds, not minutes.
name: tiny
families: [free_fall, dam_break]
resolution: 16
frames: 24
every: 4          # save every k-th frame
fps: 60
splits: {train: 1, val: 1, test: 1}   # simulations per family
substeps: last   # last: the last substep of every k-th frame (the paper); all: every substep of it
