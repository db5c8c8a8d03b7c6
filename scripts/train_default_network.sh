#!/usr/bin/env bash
# Reproduce the network shipped in src/neuroflip/assets/nn_default.ckpt (since 2026-12-17,
# issue 12, scripts/issue12_shallow.sh): issue 13's `local` at 27 wide (model.width_mult=
# 1.3333 of 21 inputs) with two hidden layers (model.layers=2). The ones shipped before are
# carried: assets/nn_narrow28.ckpt (four hidden layers of 27, solver.checkpoint=narrow28,
# model.layers=4 here) and assets/nn_local56.ckpt (four of 56, solver.checkpoint=local56,
# model.layers=4 model.width_mult=2.6667 here). features=beta2r, model.target=local: the
# residual's shape and the geometry in, a step homogeneous in the residual out; frame
# units, p_prev noise 0.1 of the frame's rms change, cosine schedule, the checkpoint with
# the best validation residual of 10 epochs, seed 0, on the s13 data: the small preset
# with every substep of every 5th frame, three families (free_fall, dam_break, tank),
# shard 0 (15 simulations, 22.5 M samples). About 6 min of data and 8 min of training on
# this 2-core machine (2026-12-17); the data is kept if it exists.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=data/s13_shard0.h5
.venv/bin/neuroflip-generate preset=small preset.substeps=all \
  "preset.families=[free_fall,dam_break,tank]" shard=0 output=$DATA progress=false
rm -rf outputs/default_network  # a fresh run: no earlier checkpoints beside the new ones
.venv/bin/neuroflip-train "data.path=[$DATA]" data.train_sims=9 model.units=frame \
  data.p_prev_noise=0.1 data.p_prev_noise_of=change model.lr_schedule=cosine \
  callbacks.model_checkpoint.monitor=val/rel_residual trainer.max_epochs=10 \
  +trainer.limit_val_batches=200 model.target=local features=beta2r model.width_mult=1.3333 \
  model.layers=2 seed=0 hydra.run.dir=outputs/default_network trainer.enable_progress_bar=false
best=$(python3 -c "import json;print(json.load(open('outputs/default_network/metrics.json'))['best_checkpoint'])")
.venv/bin/python scripts/export_network.py "$best"
