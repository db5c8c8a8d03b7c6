# feature vector beta (see src/neuroflip/learn/features.py)
name: beta
