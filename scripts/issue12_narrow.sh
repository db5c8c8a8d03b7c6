#!/usr/bin/env bash
# Issue 12's network experiment: the shipped `local` network at half its width (28 wide,
# model.width_mult=1.3333, a quarter of the layers' FLOP per cell), one change, the same
# recipe, data and seed as scripts/train_default_network.sh. Then
#   - in the loop on issue 13's six scenes (neuroflip-bench task=loop), as shipped and with
#     the two inference options, beside PCG and the shipped network (their runs are reused
#     from OUT13's scenes where scripts/issue13_acceptance.sh left them);
#   - its speed on identical systems (neuroflip-bench task=nn_speed, no whole-step part),
#     the shipped network measured in the same way just before it.
# Writes docs/figures/issue12_narrow{,_speed}.md and issue12_narrow_volume.png.
#   bash scripts/issue12_narrow.sh    # ~8 min of training and ~25 min of runs here (2 cores)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin
DATA=data/s13_shard0.h5
RUN=${RUN:-outputs/narrow28}
OUT=${OUT:-outputs/i12n}
OUT13=${OUT13:-outputs/i13f}
$PY/neuroflip-generate preset=small preset.substeps=all \
  "preset.families=[free_fall,dam_break,tank]" shard=0 output=$DATA progress=false
if [ ! -f "$RUN/metrics.json" ]; then
  $PY/neuroflip-train "data.path=[$DATA]" data.train_sims=9 model.units=frame \
    data.p_prev_noise=0.1 data.p_prev_noise_of=change model.lr_schedule=cosine \
    callbacks.model_checkpoint.monitor=val/rel_residual trainer.max_epochs=10 \
    +trainer.limit_val_batches=200 model.target=local features=beta2r model.width_mult=1.3333 \
    seed=0 hydra.run.dir=$RUN trainer.enable_progress_bar=false
fi
CKPT=$(python3 -c "import json;print(json.load(open('$RUN/metrics.json'))['best_checkpoint'])")
mkdir -p "$OUT"
if [ -d "$OUT13/scenes/runs" ] && [ ! -d "$OUT/scenes/runs" ]; then
  mkdir -p "$OUT/scenes" && cp -r "$OUT13/scenes/runs" "$OUT/scenes/"
fi
NETS="+loop.networks={shipped: null, shipped_it2: {checkpoint: null, iterations: 2}, \
narrow28: $CKPT, narrow28_it2: {checkpoint: $CKPT, iterations: 2}}"
$PY/neuroflip-bench task=loop "$NETS" 'loop.mass_fix=[false,true]' hydra.run.dir="$OUT/scenes" \
  | tee "$OUT/scenes.log"
SPEED='nn_speed.step_resolutions=[]'
$PY/neuroflip-bench task=nn_speed "$SPEED" hydra.run.dir="$OUT/speed_shipped" \
  | tee "$OUT/speed_shipped.log"
$PY/neuroflip-bench task=nn_speed "$SPEED" nn_speed.network="$CKPT" \
  hydra.run.dir="$OUT/speed_narrow28" | tee "$OUT/speed_narrow28.log"
mkdir -p docs/figures
cp "$OUT/scenes/loop.md" docs/figures/issue12_narrow.md
cp "$OUT/scenes/loop_volume.png" docs/figures/issue12_narrow_volume.png
{
  echo "# The shipped network (56 wide) and narrow28 (28 wide) on identical systems"
  echo
  echo "\`neuroflip-bench task=nn_speed 'nn_speed.step_resolutions=[]' [nn_speed.network=...]\`"
  for n in shipped narrow28; do
    echo
    echo "## $n"
    echo
    echo '```'
    grep -E "^(CPU|matmul|R=|target)" "$OUT/speed_$n.log"
    echo '```'
  done
} > docs/figures/issue12_narrow_speed.md
grep -h "^target:" "$OUT/scenes.log" "$OUT/speed_shipped.log" "$OUT/speed_narrow28.log"
