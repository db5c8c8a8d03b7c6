# Data-parallel over devices and nodes (each rank reads its own share of the frames).
_target_: lightning.Trainer
accelerator: auto
strategy: ddp
devices: 2
num_nodes: 1
max_epochs: 15
sync_batchnorm: false
log_every_n_steps: 20
