# feature vector beta2 (see src/neuroflip/learn/features.py)
name: beta2
