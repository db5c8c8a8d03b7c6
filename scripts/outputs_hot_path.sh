#!/usr/bin/env bash
# Issue 14's "off the hot path", measured two ways (about 3 min here):
# 1. the step with output.meshes_every=0 (and no renders) now against the code before
#    the meshes existed (BEFORE, a commit: checked out into a temporary worktree), the two
#    in turn five times, dam_obstacles R = 48, 60 frames; medians of step_ms;
# 2. whether work between frames moves the step: the same simulation with nothing, a
#    4 ms sleep, or a mesh between frames, in one process (README: it did not, within
#    noise, on 2026-12-15).
#   bash scripts/outputs_hot_path.sh [BEFORE]
set -euo pipefail
cd "$(dirname "$0")/.."
BEFORE=${1:-45a4bfb}
PY=$PWD/.venv/bin/python
T=$(mktemp -d)
git worktree add -q "$T/before" "$BEFORE"
trap 'git worktree remove --force "$T/before"; rm -rf "$T"' EXIT
sim() {  # src dir, run dir
  (cd "$T" && PYTHONPATH=$1 $PY -m neuroflip.apps.simulate scene=dam_obstacles resolution=48 \
    frames=60 output.render_every=0 progress=false hydra.run.dir=$2 > /dev/null 2>&1)
  $PY -c "import json;print(json.load(open('$2/summary.json'))['medians']['step_ms'])"
}
sim "$T/before/src" "$T/warm_before" > /dev/null   # compile both first
sim "$PWD/src" "$T/warm_now" > /dev/null
before=(); now=()
for rep in 1 2 3 4 5; do
  before+=("$(sim "$T/before/src" "$T/before_$rep")")
  now+=("$(sim "$PWD/src" "$T/now_$rep")")
done
$PY - "${before[*]}" "${now[*]}" <<'PY'
import statistics, sys
b = [float(x) for x in sys.argv[1].split()]
n = [float(x) for x in sys.argv[2].split()]
print(f"step ms, meshes off: before {b}, now {n}")
r = statistics.median(n) / statistics.median(b)
print(f"target: step_ms_meshes_off_over_before = {r:.3f} (<= 1.05) {'met' if r <= 1.05 else 'not met'}")
PY
$PY - <<'PY'
import statistics, time
from neuroflip.pipeline.config import build_simulation, compose
from neuroflip.viz.mesh import level_set_mesh
def run(between):
    sim = build_simulation(compose("simulate", ["scene=dam_obstacles", "resolution=48"]))
    ms = []
    for _ in range(40):
        ms.append(sim.advance_frame()["step_ms"])
        between(sim)
    return statistics.median(ms)
modes = {"nothing": lambda s: None, "sleep 4 ms": lambda s: time.sleep(0.004),
         "a mesh": lambda s: level_set_mesh(s.phi, s.dx, 1.0, 1)}
got = {k: [] for k in modes}
for rep in range(3):
    for k, f in modes.items():
        got[k].append(run(f))
for k, v in got.items():
    print(f"between frames {k:10s}: step {statistics.median(v):6.2f} ms  ({[round(x, 2) for x in v]})")
PY
