_target_: lightning.Trainer
accelerator: gpu
devices: 1
max_epochs: 15
deterministic: false
log_every_n_steps: 20
