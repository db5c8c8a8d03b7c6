#!/usr/bin/env bash
# Issue 13, fourth session: the network as a step of an iterative solver. sims09's recipe
# (frame units, p_prev noise 0.1, cosine, checkpoint by the validation residual, shard 0's
# nine training simulations of the s13 data, 10 epochs), one change at a time:
#   base:   the recipe as it is (sims09 retrained on shard 0 alone: the same training
#           simulations, shard 0's validation and test splits)
#   delta:  model.target=delta (the layers predict p - p_prev, added back to p_prev), the
#           p_prev noise a share of the frame's rms change (data.p_prev_noise_of=change: a
#           share of its rms p, as for base, is 10-1000x the change in a deep tank, and the
#           first try, with it, learned to denoise: val residual 0.62 -> 0.82 in epoch 2)
#   resid:  delta plus features=beta2r (the residual of p_prev on the step's system at the
#           cell and its six neighbours, and the cell's diagonal), the hidden width kept at
#           beta2*'s 56 (model.width_mult=1.5556 of 36 inputs): inputs change, not capacity
#   local:  resid with model.target=local: the layers read the residual's shape (over its
#           rms on the cell and its neighbours) and the geometry, not the pressure's level,
#           and their output times that rms is the change (positively homogeneous in the
#           residual; resid's first step on ball_hits_surface met residuals 200x the
#           training's at a few cells and failed), 21 inputs, width 56 (width_mult=2.6667)
#   local_s1: local with seed=1 (how much of the row is the seed)
#   it2:    resid and local applied twice a step (solver.iterations=2: the second pass reads the
#           first one's pressure as p_prev), in the table only
#   jacobi: no network: 1 and 4 warm-started Jacobi sweeps per step after the same 8 PCG
#           frames (omega 2/3), what a local operator of the network's reach does in the loop
# then every network (and the Jacobi rows) on issue 13's six scenes, the raw network.
# Needs data/s13_shard0.h5 (the first shard of bash scripts/data_scale.sh, ~4 min here).
# Every stage skips what exists, so it resumes.
#   bash scripts/issue13_residual.sh      # ~25 min of training, ~25 min of tables here
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin
OUT=${OUT:-outputs/i13d}
STAGES=${STAGES:-"data resid local local_s1 base delta it2 jacobi table"}
has() { [[ " $STAGES " == *" $1 "* ]]; }
SOLVERS="{}"
if has jacobi; then
  J="name: jacobi, tol: null, check_every: 1, omega: 0.6667, warm_start: true, warmup_frames: 8"
  SOLVERS="{jacobi1_warm: {$J, max_iters: 1}, jacobi4_warm: {$J, max_iters: 4}}"
fi
DATA=data/s13_shard0.h5
RECIPE="data.path=[$DATA] data.train_sims=9 model.units=frame data.p_prev_noise=0.1 \
  model.lr_schedule=cosine callbacks.model_checkpoint.monitor=val/rel_residual \
  trainer.max_epochs=10 +trainer.limit_val_batches=200 trainer.enable_progress_bar=false seed=0"
mkdir -p "$OUT"
if has data; then
  $PY/neuroflip-generate preset=small preset.substeps=all \
    "preset.families=[free_fall,dam_break,tank]" shard=0 output=$DATA progress=false \
    hydra.run.dir="$OUT/generate"
fi
best() { ls "$1"/checkpoints/best-*.ckpt | tail -1; }
train() {  # name, then overrides (the later of two equal keys wins)
  local name=$1; shift
  [ -f "$OUT/$name/metrics.json" ] && return 0
  rm -rf "${OUT:?}/$name"
  $PY/neuroflip-train $RECIPE "$@" hydra.run.dir="$OUT/$name"
}
DELTA="model.target=delta data.p_prev_noise_of=change"
has resid && train resid $DELTA features=beta2r model.width_mult=1.5556
LOCAL="model.target=local data.p_prev_noise_of=change features=beta2r model.width_mult=2.6667"
has local && train local $LOCAL
has local_s1 && train local_s1 $LOCAL seed=1
has base && train base
has delta && train delta $DELTA
if has table; then
  nets=""
  for n in base delta resid local local_s1; do
    [ -f "$OUT/$n/metrics.json" ] && nets="$nets, $n: $(best $OUT/$n)"
  done
  for n in resid local; do  # two passes a step
    if has it2 && [ -f "$OUT/$n/metrics.json" ]; then
      nets="$nets, ${n}_it2: {checkpoint: $(best $OUT/$n), iterations: 2}"
    fi
  done
  $PY/neuroflip-bench task=loop "+loop.networks={${nets#, }}" "loop.mass_fix=${MASS_FIX:-[false]}" \
    "+loop.solvers=$SOLVERS" loop.test_data=$DATA hydra.run.dir="$OUT/table"
fi
