model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${run_dir}/checkpoints
  filename: "best-epoch{epoch:03d}"   # no "=" in the name: paths stay Hydra-override safe
  auto_insert_metric_name: false
  monitor: val/loss
  mode: min
  save_last: true
  save_top_k: 1
data_wait:
  _target_: neuroflip.learn.callbacks.DataWaitTimer
