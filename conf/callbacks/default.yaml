model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${run_dir}/checkpoints
  filename: "best-epoch{epoch:03d}"   # no "=" in the name: paths stay Hydra-override safe
  auto_insert_metric_name: false
  monitor: val/loss
  mode: min
  save_last: false   # last.ckpt is the callback below's: Lightning (2.6) writes save_last's copy only in an epoch that improved the monitor, so a resumed run lost every epoch since its best
  save_top_k: 1
data_wait:
  _target_: neuroflip.learn.callbacks.DataWaitTimer
last_checkpoint:     # checkpoints/last.ckpt after every epoch (ckpt_path=... resumes from it)
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${run_dir}/checkpoints
  filename: last
  monitor: null
  save_top_k: 1
  enable_version_counter: false
