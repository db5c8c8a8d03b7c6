#!/usr/bin/env bash
# Issue 13: one change at a time on sims09 (the best raw network of the data-scale curve:
# r2's recipe, frame units, p_prev noise 0.1, cosine, checkpoint by the validation
# residual; shard 0's nine training simulations of the s13 data, 10 epochs), then every
# network on issue 13's six scenes (the raw network; MASS_FIX="[false,true]" adds the fix).
#   s1:     the same run with seed 1 (how much of a row is the seed)
#   w10:    loss.w=10 (L_d weighed ten times L_p)
#   wv50:   loss.w_v=50 (the volume term: each frame's summed residual squared per cell;
#           on PCG's test states sims09's is 1-3 orders below its L_d, so w_v=1 would not
#           move it)
#   dagger: DAgger round 3, sims09 driving shard 0's scenes (correction on, and off with
#           jittered seeding; a step beyond residual 2 is PCG's), PCG targets
#   dg:     sims09's recipe on shard 0 plus that DAgger data
#   dagger4: DAgger round 4, sims09 driving again (round 3's network, dg, is worse than
#           sims09 in every scene; correction on only: where every driver so far blew
#           up), with the Courant guard too (a step moving a face by more than
#           2 cells is PCG's: driver.max_courant=2)
#   dg4:    dg's data plus round 4's
#           (dagger4 and dg4 were not run yet: 2026-12-15 ran s1 w10 wv50 dagger dg table)
# Needs data/s13_shard{0..4}.h5 (bash scripts/data_scale.sh) and sims09
# (outputs/data_scale/sims09). Every stage skips what exists, so it resumes.
#   bash scripts/issue13_sims09_ablation.sh   # ~100 min of training, ~15 min of data, ~35 of tables
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin
OUT=${OUT:-outputs/i13c}
STAGES=${STAGES:-"s1 w10 wv50 dagger dg dagger4 dg4 table"}
has() { [[ " $STAGES " == *" $1 "* ]]; }
ALL="[data/s13_shard0.h5,data/s13_shard1.h5,data/s13_shard2.h5,data/s13_shard3.h5,data/s13_shard4.h5]"
RECIPE="model.units=frame data.p_prev_noise=0.1 model.lr_schedule=cosine \
  callbacks.model_checkpoint.monitor=val/rel_residual trainer.max_epochs=10 \
  +trainer.limit_val_batches=200 trainer.enable_progress_bar=false seed=0"
mkdir -p "$OUT"
best() { ls "$1"/checkpoints/best-*.ckpt | tail -1; }
train() {  # name, then overrides (the later of two equal keys wins)
  local name=$1; shift
  [ -f "$OUT/$name/metrics.json" ] && return 0
  rm -rf "${OUT:?}/$name"
  $PY/neuroflip-train $RECIPE "$@" hydra.run.dir="$OUT/$name"
}
SIMS09=outputs/data_scale/sims09
has s1 && train sims09_s1 "data.path=$ALL" data.train_sims=9 seed=1
has w10 && train sims09_w10 "data.path=$ALL" data.train_sims=9 loss.w=10
has wv50 && train sims09_wv50 "data.path=$ALL" data.train_sims=9 loss.w_v=50
if has dagger; then
  for vc in on off; do
    extra=""
    [ $vc = off ] && extra="sim.volume_correction=false sim.jitter=1.0"
    $PY/neuroflip-generate preset=small preset.substeps=all \
      "preset.families=[free_fall,dam_break,tank]" driver.name=nn \
      driver.checkpoint="$(best $SIMS09)" driver.fallback=pcg driver.max_residual=2.0 $extra \
      output=data/dagger3_${vc}_shard0.h5 progress=false hydra.run.dir="$OUT/generate_$vc"
  done
fi
has dg && train sims09_dg "data.path=[data/s13_shard0.h5,data/dagger3_on_shard0.h5,data/dagger3_off_shard0.h5]"
if has dagger4; then
  $PY/neuroflip-generate preset=small preset.substeps=all \
    "preset.families=[free_fall,dam_break,tank]" driver.name=nn \
    driver.checkpoint="$(best $SIMS09)" driver.fallback=pcg driver.max_residual=2.0 \
    driver.max_courant=2.0 output=data/dagger4_on_shard0.h5 progress=false \
    hydra.run.dir="$OUT/generate4_on"
fi
has dg4 && train sims09_dg4 "data.path=[data/s13_shard0.h5,data/dagger3_on_shard0.h5,data/dagger3_off_shard0.h5,data/dagger4_on_shard0.h5]"
if has table; then
  nets="{sims09: $(best $SIMS09)"
  for n in sims09_s1 sims09_w10 sims09_wv50 sims09_dg sims09_dg4; do
    [ -f "$OUT/$n/metrics.json" ] && nets="$nets, $n: $(best $OUT/$n)"
  done
  $PY/neuroflip-bench task=loop "+loop.networks=$nets}" "loop.mass_fix=${MASS_FIX:-[false]}" \
    loop.test_data=data/s13_shard0.h5 hydra.run.dir="$OUT/table"
fi
