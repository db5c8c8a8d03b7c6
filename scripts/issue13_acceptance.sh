#!/usr/bin/env bash
# Issue 13's acceptance, measured on the shipped network (src/neuroflip/assets/nn_default.ckpt)
# as it ships and with the two inference options of the network path: solver.mass_fix (each
# AIR-touching region's net surface flux made an exact solve's, one O(n) pass) and
# solver.iterations=2 (the network applied twice a step, the second pass reading the first
# one's pressure). No guard, no hybrid; the -off scenes have the volume correction off.
#   scenes: the six of conf/bench.yaml's loop.scenes, PCG beside them (the reference)
#   seeds:  tank_off again with the particles seeded from sim.seed 1 and 2 (the item that
#           missed before, to see how much of a margin is the seeding's)
# Kept runs are reused (loop.reuse), so a rerun measures only what changed.
# Writes docs/figures/issue13_acceptance{,_seeds}.md and issue13_acceptance_volume.png.
#   bash scripts/issue13_acceptance.sh    # ~14 min here (2 cores)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin
OUT=${OUT:-outputs/i13f}
NETS='+loop.networks={shipped: null, shipped_it2: {checkpoint: null, iterations: 2}}'
mkdir -p "$OUT"
$PY/neuroflip-bench task=loop "$NETS" 'loop.mass_fix=[false,true]' hydra.run.dir="$OUT/scenes" \
  | tee "$OUT/scenes.log"
T="scene: reciprocating_tank, resolution: 40, frames: 300"
$PY/neuroflip-bench task=loop "$NETS" 'loop.mass_fix=[false,true]' \
  "loop.scenes=[{name: tank_off_s1, $T, sim: {volume_correction: false, jitter: 1.0, seed: 1}}, \
{name: tank_off_s2, $T, sim: {volume_correction: false, jitter: 1.0, seed: 2}}]" \
  hydra.run.dir="$OUT/seeds" | tee "$OUT/seeds.log"
mkdir -p docs/figures
cp "$OUT/scenes/loop.md" docs/figures/issue13_acceptance.md
cp "$OUT/seeds/loop.md" docs/figures/issue13_acceptance_seeds.md
cp "$OUT/scenes/loop_volume.png" docs/figures/issue13_acceptance_volume.png
grep -h "^target:" "$OUT/scenes.log" "$OUT/seeds.log"
