# The whole pipeline, data to figures, in under 30 minutes on a 2-core machine.
name: small
families: [free_fall, dam_break]
resolution: 40
frames: 300
every: 5
fps: 60
splits: {train: 3, val: 1, test: 1}
substeps: last   # last: the last substep of every k-th frame (the paper); all: every substep of it
