#!/usr/bin/env bash
# Issue 13's ablation: one change at a time, each network measured in the loop
# (neuroflip-bench task=loop) and on one common test split. Every stage is skipped when
# its output exists, so the script resumes where it was stopped (data generation resumes
# inside a dataset too). About 2 h on a 2-core machine (2026-12-15); run nothing else beside it.
#   bash scripts/ablation_loop.sh            # everything, then the table
#   STAGES="data r0" bash scripts/ablation_loop.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin
OUT=${OUT:-outputs/ablation}
EPOCHS=${EPOCHS:-10}
MASS_FIX=${MASS_FIX:-"[false,true]"}   # the table: each network with and without the mass fix
SCENES=${SCENES:-"[dam_obstacles_off,dam_obstacles_on]"}   # the table's scenes (conf/bench.yaml loop.scenes)
STAGES=${STAGES:-"data r0 r1g r1f r1n r2 r2b dagger1 r3 r3n dagger2 r4 r5 table"}
mkdir -p "$OUT"
has() { [[ " $STAGES " == *" $1 "* ]]; }
best() { ls "$OUT/$1"/checkpoints/best-*.ckpt | tail -1; }
# the PCG data: small preset, every substep of every 5th frame, three families
D=data/s13_shard0.h5
FF_DB="[data/s13_shard0.sims/free_fall_*.h5,data/s13_shard0.sims/dam_break_*.h5]"
COMMON="model.lr_schedule=cosine callbacks.model_checkpoint.monitor=val/rel_residual \
  trainer.max_epochs=$EPOCHS trainer.enable_progress_bar=false seed=0"
train() {  # name, then overrides
  local name=$1; shift
  [ -f "$OUT/$name/metrics.json" ] && return 0
  rm -rf "${OUT:?}/$name"
  $PY/neuroflip-train $COMMON "$@" hydra.run.dir="$OUT/$name"
}
if has data; then
  $PY/neuroflip-generate preset=small preset.substeps=all \
    "preset.families=[free_fall,dam_break,tank]" output=$D progress=false
fi
# step 1: all substeps, a cosine schedule, checkpoints by the validation residual; the
# units one at a time (p_hat: the paper's; gravity; frame)
has r0 && train r0_p_hat "data.path=$FF_DB" model.units=p_hat
has r1g && train r1_gravity "data.path=$FF_DB" model.units=gravity
has r1f && train r1_frame "data.path=$FF_DB" model.units=frame
# step 1b: every frame weighed by its relative errors (loss.normalize=frame), PCG data
has r1n && train r1n_frame_norm "data.path=$FF_DB" model.units=frame loss.normalize=frame
# step 3a: noise on p_prev (the cheap first step against covariate shift)
has r2 && train r2_noise "data.path=$FF_DB" model.units=frame data.p_prev_noise=0.1
has r2b && train r2b_noise03 "data.path=$FF_DB" model.units=frame data.p_prev_noise=0.3
# step 3b: DAgger rounds: the last round's network drives the same scenes (the volume
# correction on, and off with jittered seeding), PCG solves every stored system; the
# next network trains on the PCG data and every round's data
dagger() {  # round, driving network's run, then generate overrides
  local round=$1 net=$2; shift 2
  for vc in on off; do
    local extra=""
    [ $vc = off ] && extra="sim.volume_correction=false sim.jitter=1.0"
    $PY/neuroflip-generate preset=small preset.substeps=all "preset.families=[free_fall,dam_break]" \
      driver.name=nn driver.checkpoint="$(best "$net")" $extra "$@" \
      output=data/dagger${round}_${vc}_shard0.h5 progress=false
  done
}
# round 1: the network alone drives; where it blows up (every free_fall scene with the
# correction on, at the impact) its simulation stops and its frames so far are kept
has dagger1 && dagger 1 r1_frame
DG1="data/dagger1_on_shard0.h5,data/dagger1_off_shard0.h5"
has r3 && train r3_dagger1 "data.path=[${FF_DB:1:-1},$DG1]" model.units=frame
# step 1b on the DAgger data: every frame weighed by its relative errors (the DAgger frames'
# p / rms(d_hat) spans 1..56, so a few frames dominated r3's mean L_p)
has r3n && train r3n_dagger1_norm "data.path=[${FF_DB:1:-1},$DG1]" model.units=frame \
  loss.normalize=frame
# round 2: a step whose prediction leaves a residual above 2 is PCG's and the simulation
# goes on (DAgger's mixed policy), so the impacts themselves are in the data
# (driven by r3n, the better of round 1's two; from here on the frame-normalised loss)
has dagger2 && dagger 2 r3n_dagger1_norm driver.fallback=pcg driver.max_residual=2.0
DG2="data/dagger2_on_shard0.h5,data/dagger2_off_shard0.h5"
has r4 && train r4_dagger2 "data.path=[${FF_DB:1:-1},$DG1,$DG2]" model.units=frame \
  loss.normalize=frame
# step 4: the tank family (resting and shaken tanks, Fig. 13) in the PCG data: r1n's recipe
# on all three families (one change against r1n)
has r5 && train r5_tank "data.path=$D" model.units=frame loss.normalize=frame
if has table; then
  nets="{shipped: null"
  for n in r0_p_hat r1_gravity r1_frame r1n_frame_norm r2_noise r2b_noise03 r3_dagger1 r3n_dagger1_norm r4_dagger2 r5_tank; do
    [ -f "$OUT/$n/metrics.json" ] && nets="$nets, $n: $(best $n)"
  done
  nets="$nets}"
  # every run is kept in $OUT/table/runs/: a later call measures only what is new
  $PY/neuroflip-bench task=loop "+loop.networks=$nets" "loop.mass_fix=$MASS_FIX" \
    "loop.only=$SCENES" loop.test_data=$D hydra.run.dir="$OUT/table"
fi
