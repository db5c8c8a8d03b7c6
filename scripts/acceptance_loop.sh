#!/usr/bin/env bash
# Issue 13's acceptance runs for the networks NETS (a +loop.networks=... override), each as
# is and with solver.mass_fix, beside PCG: the six scenes of conf/bench.yaml's loop.scenes
# into OUT/scenes, then tank_off with the particles seeded from sim.seed 1 and 2 into
# OUT/seeds (logs OUT/scenes.log, OUT/seeds.log). Kept runs are reused (loop.reuse).
#   bash scripts/acceptance_loop.sh "$NETS" OUT    (scripts/issue13_acceptance.sh, issue12_narrow.sh)
set -euo pipefail
cd "$(dirname "$0")/.."
NETS=$1
OUT=$2
PY=.venv/bin
mkdir -p "$OUT"
$PY/neuroflip-bench task=loop "$NETS" 'loop.mass_fix=[false,true]' hydra.run.dir="$OUT/scenes" \
  | tee "$OUT/scenes.log"
T="scene: reciprocating_tank, resolution: 40, frames: 300"
$PY/neuroflip-bench task=loop "$NETS" 'loop.mass_fix=[false,true]' \
  "loop.scenes=[{name: tank_off_s1, $T, sim: {volume_correction: false, jitter: 1.0, seed: 1}}, \
{name: tank_off_s2, $T, sim: {volume_correction: false, jitter: 1.0, seed: 2}}]" \
  hydra.run.dir="$OUT/seeds" | tee "$OUT/seeds.log"
