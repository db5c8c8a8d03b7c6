# Data-parallel over devices and nodes: one process per device (gloo on CPUs, NCCL on GPUs);
# each rank reads its own share of the frames (Lightning's distributed sampler), rank 0
# writes the checkpoints and the TensorBoard run. The other keys are cpu.yaml's.
#   neuroflip-train trainer=ddp trainer.accelerator=cpu trainer.devices=2 data.path=...
defaults:
  - cpu
  - _self_

accelerator: auto
strategy: ddp
devices: 2
num_nodes: 1
sync_batchnorm: false
