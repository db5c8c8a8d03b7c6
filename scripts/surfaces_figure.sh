#!/usr/bin/env bash
# Issue 14's figure and video: dam_obstacles at R = 64 with PCG, renders and meshes every
# 2 frames, an mp4 from each, then docs/figures/surfaces.png (frames 40 and 100: the old
# look (480x320, raw level set), today's render, the mesh as another tool would draw it).
#   bash scripts/surfaces_figure.sh        # ~2 min on a 2-core machine
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
RUN=${RUN:-outputs/surfaces/dam_obstacles_R64}
if [ ! -f "$RUN/summary.json" ]; then
  $BIN/neuroflip-simulate scene=dam_obstacles resolution=64 frames=120 progress=false \
    output.render_every=2 output.meshes_every=2 hydra.run.dir="$RUN"
fi
$BIN/neuroflip-render "$RUN" --no-progress
$BIN/neuroflip-render "$RUN" --source meshes --output "$RUN/video_meshes.mp4" --no-progress
$BIN/python - "$RUN" <<'PY'
import json, sys
from pathlib import Path

import matplotlib
matplotlib.use("Agg")
import matplotlib.image as mpimg
import matplotlib.pyplot as plt
import numpy as np
import trimesh

from neuroflip.pipeline.config import build_simulation
from neuroflip.viz.render import render_meshes, render_surface
from omegaconf import OmegaConf

run = Path(sys.argv[1])
info = json.loads((run / "summary.json").read_text())
cfg = OmegaConf.create(info["config"])
frames = [40, 100]
sim = build_simulation(cfg)
ext = np.asarray(info["grid"]) * info["dx"]
solid = sim.solid_sdf / sim.dx if sim.solid_sdf is not None else None
obstacles = trimesh.load(run / "meshes" / "obstacles.ply", force="mesh")
rows = []
for f in frames:
    while sim.frame < f:
        sim.advance_frame()
    old = render_surface(sim.phi, solid, sim.dx, ext, 480, 320, smoothing=0.0)
    new = mpimg.imread(run / "renders" / f"frame_{f:06d}.png")[..., :3]
    liquid = trimesh.load(run / "meshes" / f"frame_{f:06d}.ply", force="mesh")
    mesh = render_meshes([(liquid, "liquid"), (obstacles, "obstacle")], ext, 960, 540)
    rows.append((f, old, new, mesh, len(liquid.faces)))
cols = ["before: 480x320, raw level set", "render (960x540, output.render_smoothing=1)",
        "meshes/frame_*.ply drawn by neuroflip-render"]
fig, axes = plt.subplots(len(rows), 3, figsize=(15, 3.0 * len(rows) + 0.4), dpi=110)
for r, (f, *imgs, nf) in enumerate(rows):
    for c, img in enumerate(imgs):
        ax = axes[r][c]
        ax.imshow(np.clip(img, 0, 1), extent=(0, 16, 0, 9))
        ax.set_xticks([]); ax.set_yticks([])
        if r == 0:
            ax.set_title(cols[c], fontsize=9)
        if c == 2:
            ax.set_xlabel(f"{nf} triangles", fontsize=8)
    axes[r][0].set_ylabel(f"frame {f}", fontsize=9)
fig.suptitle("dam_obstacles, R = 64, PCG (bash scripts/surfaces_figure.sh)", fontsize=10)
fig.tight_layout()
out = Path("docs/figures/surfaces.png")
fig.savefig(out)
print(f"wrote {out}")
s = info.get("output_ms_per_write", {})
print("per write here:", {k: round(v, 1) for k, v in s.items()},
      "step median", round(info["medians"]["step_ms"], 1), "ms")
PY
