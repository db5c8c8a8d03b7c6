#!/usr/bin/env bash
# Issue 12's network experiment: the 56-wide `local` network (shipped until 2026-12-17, now
# solver.checkpoint=local56) at half its width, 27 wide (model.width_mult=1.3333 of 21
# inputs; the runs' label says narrow28), a quarter of the layers' FLOP per cell: one
# change, the same recipe, data and seed as scripts/train_default_network.sh. Then
#   - in the loop on issue 13's six scenes and tank_off at particle seeds 1 and 2
#     (neuroflip-bench task=loop), as is and with the two inference options, beside PCG
#     and the wide network (their runs are reused from OUT13 where
#     scripts/issue13_acceptance.sh left them; the committed tables' `shipped` rows are the
#     wide network's, run before the switch; a rerun labels them local56);
#   - its speed on identical systems (neuroflip-bench task=nn_speed, no whole-step part),
#     the wide network measured in the same way just before it.
# The 27-wide network is the one shipped since (assets/nn_default.ckpt).
# Writes docs/figures/issue12_narrow{,_seeds,_speed}.md and issue12_narrow_volume.png.
#   bash scripts/issue12_narrow.sh    # ~8 min of training and ~35 min of runs here (2 cores)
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
for d in scenes seeds; do
  if [ -d "$OUT13/$d/runs" ] && [ ! -d "$OUT/$d/runs" ]; then
    mkdir -p "$OUT/$d" && cp -r "$OUT13/$d/runs" "$OUT/$d/"
  fi
done
NETS="+loop.networks={local56: local56, local56_it2: {checkpoint: local56, iterations: 2}, \
narrow28: $CKPT, narrow28_it2: {checkpoint: $CKPT, iterations: 2}}"
bash scripts/acceptance_loop.sh "$NETS" "$OUT"
SPEED='nn_speed.step_resolutions=[]'
$PY/neuroflip-bench task=nn_speed "$SPEED" nn_speed.network=local56 \
  hydra.run.dir="$OUT/speed_shipped" | tee "$OUT/speed_shipped.log"
$PY/neuroflip-bench task=nn_speed "$SPEED" nn_speed.network="$CKPT" \
  hydra.run.dir="$OUT/speed_narrow28" | tee "$OUT/speed_narrow28.log"
mkdir -p docs/figures
cp "$OUT/scenes/loop.md" docs/figures/issue12_narrow.md
cp "$OUT/seeds/loop.md" docs/figures/issue12_narrow_seeds.md
cp "$OUT/scenes/loop_volume.png" docs/figures/issue12_narrow_volume.png
{
  echo "# The 56-wide local (shipped, then) and narrow28 (27 wide) on identical systems"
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
grep -h "^target:" "$OUT/scenes.log" "$OUT/seeds.log" "$OUT/speed_shipped.log" \
  "$OUT/speed_narrow28.log"
