# SLURM via submitit: one job per shard / sweep point. Edit partition and limits.
defaults:
  - submitit_slurm
partition: null
timeout_min: 240
cpus_per_task: 8
mem_gb: 32
nodes: 1
tasks_per_node: 1
array_parallelism: 64
