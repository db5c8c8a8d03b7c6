# feature vector beta1 (see src/neuroflip/learn/features.py)
name: beta1
