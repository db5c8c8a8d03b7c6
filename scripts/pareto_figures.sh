#!/usr/bin/env bash
# The run-time-vs-error figures of the README (docs/figures/pareto_*.png, pareto.md/csv):
# every solver setting on dam_obstacles at R=48 (200 frames in the loop), the shipped network dialled (guarded,
# hybrid), plus the reproduction's networks where scripts/reproduce_figures.sh made them.
#   bash scripts/pareto_figures.sh            (about 3.5 minutes on 2 cores)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin}
nets="nn"
for run in beta_w1_relu beta1_w1_relu beta2_w1_linear beta2_w0_relu; do
  ck=$(ls outputs/reproduce/small/train/$run/checkpoints/best-*.ckpt 2>/dev/null | tail -1 || true)
  [ -n "$ck" ] && nets="$nets,$run:$ck"
done
"$PY/neuroflip-bench" task=pareto pareto.resolution=48 pareto.loop_frames=200 \
  "pareto.networks=[$nets]" \
  pareto.figures_dir=docs/figures hydra.run.dir=outputs/bench/pareto_r48 "$@"
