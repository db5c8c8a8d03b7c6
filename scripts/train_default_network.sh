#!/usr/bin/env bash
# Reproduce the network shipped in src/neuroflip/assets/nn_default.ckpt:
# the small preset's data, beta2*, w = 1, ReLU, 15 epochs, seed 0 (about 6 minutes here).
set -euo pipefail
cd "$(dirname "$0")/.."
rm -rf outputs/default_network  # a fresh run: no earlier checkpoints beside the new ones
.venv/bin/neuroflip-generate preset=small progress=false
.venv/bin/neuroflip-train features=beta2 loss.w=1 model.activation=relu seed=0 \
  'data.path=data/small_shard*.h5' hydra.run.dir=outputs/default_network \
  trainer.enable_progress_bar=false
best=$(python3 -c "import json;print(json.load(open('outputs/default_network/metrics.json'))['best_checkpoint'])")
.venv/bin/python scripts/export_network.py "$best"
