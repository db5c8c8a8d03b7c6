# submitit's local executor: the same jobs neuroflip_slurm.yaml sends to SLURM, run as local
# processes (all at once, each with its own log under <sweep dir>/.submitit/). Use it to try
# a sweep's cluster path on one machine; switch to SLURM with hydra/launcher=neuroflip_slurm.
defaults:
  - submitit_local
timeout_min: 60
cpus_per_task: 1
tasks_per_node: 1
nodes: 1
