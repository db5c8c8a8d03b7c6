"""File formats: meshes in, run outputs and frame records out (HDF5 via h5py)."""
