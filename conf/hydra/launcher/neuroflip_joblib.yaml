# Local processes for multiruns (data shards, sweeps): one job per core.
defaults:
  - joblib
n_jobs: 2
backend: loky
prefer: processes
