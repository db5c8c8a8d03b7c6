# feature vector beta2r: beta2, the residual of p_prev on the step's system at the cell and its
# six neighbours, and the cell's diagonal (not the paper's; src/neuroflip/learn/features.py)
name: beta2r
