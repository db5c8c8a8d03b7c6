_target_: lightning.Trainer
accelerator: cpu
devices: 1
max_epochs: 15
deterministic: true
log_every_n_steps: 20
enable_progress_bar: true
gradient_clip_val: null
