#!/usr/bin/env bash
# Issue 13, fifth session: the volume correction as a position correction
# (sim.volume_mode=position; auto, the default since 2026-12-16, gives it to the network and
# to fixed sweep counts, PCG keeps velocity), then DAgger with `local` driving.
#   table:   issue 13's six scenes with PCG, 1 and 4 warm Jacobi sweeps, `local` and
#            `local_s1` (scripts/issue13_residual.sh's networks, which it trains): the
#            correction-on scenes now correct positions, the -off ones are as before
#   dagger:  `local` drives the s13 scenes (small preset, every substep of every 5th frame,
#            three families, shard 0), the correction off and the seeding jittered (the raw
#            network's setting, where tank_off's minimum misses), the steps it gets badly
#            wrong PCG's (driver.fallback=pcg, max_residual 2, max_courant 2); PCG's
#            solution of every stored system is the target
#   local_dl: local's recipe on the s13 data and the DAgger data together (every training
#            simulation of both), nothing else changed
#   table2:  the table again with local_dl
# Needs outputs/i13d/{local,local_s1} (bash scripts/issue13_residual.sh) and data/s13_shard0.h5.
# Every stage skips what exists, so it resumes.
#   bash scripts/issue13_position.sh      # ~13 min a table, ~12 min of data, ~40 min of training here
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin
OUT=${OUT:-outputs/i13e}
I13D=${I13D:-outputs/i13d}
STAGES=${STAGES:-"table dagger local_dl table2"}
has() { [[ " $STAGES " == *" $1 "* ]]; }
best() { ls "$1"/checkpoints/best-*.ckpt | tail -1; }
J="name: jacobi, tol: null, check_every: 1, omega: 0.6667, warm_start: true, warmup_frames: 8"
SOLVERS="{jacobi1_warm: {$J, max_iters: 1}, jacobi4_warm: {$J, max_iters: 4}}"
DATA=data/s13_shard0.h5
DAGGER=data/dagger_local_off_shard0.h5
mkdir -p "$OUT"
table() {  # networks (label: checkpoint, ...)
  $PY/neuroflip-bench task=loop "+loop.networks={$1}" "+loop.solvers=$SOLVERS" \
    loop.test_data=$DATA hydra.run.dir="$OUT/table"
}
NETS="local: $(best $I13D/local), local_s1: $(best $I13D/local_s1)"
has table && table "$NETS"
if has dagger; then
  $PY/neuroflip-generate preset=small preset.substeps=all \
    "preset.families=[free_fall,dam_break,tank]" driver.name=nn \
    driver.checkpoint="$(best $I13D/local)" driver.fallback=pcg driver.max_residual=2.0 \
    driver.max_courant=2.0 sim.volume_correction=false sim.jitter=1.0 shard=0 \
    output=$DAGGER progress=false hydra.run.dir="$OUT/generate_dagger"
fi
if has local_dl && [ ! -f "$OUT/local_dl/metrics.json" ]; then
  rm -rf "${OUT:?}/local_dl"
  $PY/neuroflip-train "data.path=[$DATA,$DAGGER]" model.units=frame data.p_prev_noise=0.1 \
    model.lr_schedule=cosine callbacks.model_checkpoint.monitor=val/rel_residual \
    trainer.max_epochs=10 +trainer.limit_val_batches=200 trainer.enable_progress_bar=false \
    seed=0 model.target=local data.p_prev_noise_of=change features=beta2r \
    model.width_mult=2.6667 hydra.run.dir="$OUT/local_dl"
fi
has table2 && [ -f "$OUT/local_dl/metrics.json" ] && table "$NETS, local_dl: $(best $OUT/local_dl)"
exit 0
