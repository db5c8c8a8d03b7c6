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
bash scripts/acceptance_loop.sh "$NETS" "$OUT"
mkdir -p docs/figures
cp "$OUT/scenes/loop.md" docs/figures/issue13_acceptance.md
cp "$OUT/seeds/loop.md" docs/figures/issue13_acceptance_seeds.md
cp "$OUT/scenes/loop_volume.png" docs/figures/issue13_acceptance_volume.png
grep -h "^target:" "$OUT/scenes.log" "$OUT/seeds.log"
