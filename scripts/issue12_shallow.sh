#!/usr/bin/env bash
# Issue 12's second network experiment: the shipped 27-wide `local` network (narrow28,
# scripts/issue12_narrow.sh) with two hidden layers instead of four (model.layers=2), half
# the layers' FLOP per cell: one change, the same recipe, data and seed. Then
#   - in the loop on issue 13's six scenes and tank_off at particle seeds 1 and 2
#     (neuroflip-bench task=loop), as is and with solver.mass_fix, beside PCG and narrow28
#     (their runs are reused from OUT12 where scripts/issue12_narrow.sh left them);
#   - its speed on identical systems (neuroflip-bench task=nn_speed, no whole-step part),
#     narrow28 measured in the same way just before it.
# Writes docs/figures/issue12_shallow{,_seeds,_speed}.md and issue12_shallow_volume.png.
#   bash scripts/issue12_shallow.sh    # ~8 min of training and ~15 min of runs here (2 cores)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin
DATA=data/s13_shard0.h5
RUN=${RUN:-outputs/i12_l2}
NARROW=${NARROW:-outputs/narrow28}
OUT=${OUT:-outputs/i12s}
OUT12=${OUT12:-outputs/i12n}
$PY/neuroflip-generate preset=small preset.substeps=all \
  "preset.families=[free_fall,dam_break,tank]" shard=0 output=$DATA progress=false
train() {  # train RUN LAYERS
  if [ ! -f "$1/metrics.json" ]; then
    $PY/neuroflip-train "data.path=[$DATA]" data.train_sims=9 model.units=frame \
      data.p_prev_noise=0.1 data.p_prev_noise_of=change model.lr_schedule=cosine \
      callbacks.model_checkpoint.monitor=val/rel_residual trainer.max_epochs=10 \
      +trainer.limit_val_batches=200 model.target=local features=beta2r \
      model.width_mult=1.3333 model.layers="$2" seed=0 hydra.run.dir="$1" \
      trainer.enable_progress_bar=false
  fi
  python3 -c "import json;print(json.load(open('$1/metrics.json'))['best_checkpoint'])"
}
CK28=$(train "$NARROW" 4 | tail -1)
CKPT=$(train "$RUN" 2 | tail -1)
mkdir -p "$OUT"
for d in scenes seeds; do
  if [ -d "$OUT12/$d/runs" ] && [ ! -d "$OUT/$d/runs" ]; then
    mkdir -p "$OUT/$d/runs" && cp "$OUT12/$d/runs"/pcg__* "$OUT12/$d/runs"/narrow28__* \
      "$OUT12/$d/runs"/narrow28+mass_fix__* "$OUT/$d/runs/"
  fi
done
bash scripts/acceptance_loop.sh "+loop.networks={narrow28: $CK28, shallow2: $CKPT}" "$OUT"
SPEED='nn_speed.step_resolutions=[]'
$PY/neuroflip-bench task=nn_speed "$SPEED" nn_speed.network="$CK28" \
  hydra.run.dir="$OUT/speed_narrow28" | tee "$OUT/speed_narrow28.log"
$PY/neuroflip-bench task=nn_speed "$SPEED" nn_speed.network="$CKPT" \
  hydra.run.dir="$OUT/speed_shallow2" | tee "$OUT/speed_shallow2.log"
mkdir -p docs/figures
cp "$OUT/scenes/loop.md" docs/figures/issue12_shallow.md
cp "$OUT/seeds/loop.md" docs/figures/issue12_shallow_seeds.md
cp "$OUT/scenes/loop_volume.png" docs/figures/issue12_shallow_volume.png
{
  echo "# narrow28 (4 hidden layers of 27, shipped) and shallow2 (2 of 27) on identical systems"
  echo
  echo "\`neuroflip-bench task=nn_speed 'nn_speed.step_resolutions=[]' nn_speed.network=...\`"
  for n in narrow28 shallow2; do
    echo
    echo "## $n"
    echo
    echo '```'
    grep -E "^(CPU|matmul|R=|target)" "$OUT/speed_$n.log"
    echo '```'
  done
} > docs/figures/issue12_shallow_speed.md
grep -h "^target:" "$OUT/scenes.log" "$OUT/seeds.log" "$OUT/speed_narrow28.log" \
  "$OUT/speed_shallow2.log"
