"""The learned pressure solver: features, datasets, network, training, in-the-loop solver."""
