#!/usr/bin/env bash
# Issue 13 step 5: the data-scale curve. One recipe (r2 of scripts/ablation_loop.sh: frame
# units, p_prev noise 0.1, cosine schedule, checkpoint by the validation residual; on all
# three families) trained on the first N training simulations of five shards of the small
# preset (every substep of every 5th frame), about the same number of samples seen per
# point (~117 M: epochs x samples; the smallest set is capped at 30 epochs), then every
# network in the loop on dam_obstacles (correction off and on) and on the common test split.
# Every stage skips what exists (generation resumes inside a shard), so it resumes.
#   bash scripts/data_scale.sh      # ~17 min of data (4 new shards), ~40 min of training here
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin
OUT=${OUT:-outputs/data_scale}
SHARDS=${SHARDS:-"0 1 2 3 4"}
POINTS=${POINTS:-"1:30 3:30 9:10 18:5 45:2"}   # train_sims:epochs (9 training sims a shard)
VAL_FRAMES=${VAL_FRAMES:-200}                  # validation frames per epoch (the same for all)
STAGES=${STAGES:-"data train table figure"}
has() { [[ " $STAGES " == *" $1 "* ]]; }
mkdir -p "$OUT"
paths=""
for s in $SHARDS; do
  has data && $PY/neuroflip-generate preset=small preset.substeps=all \
    "preset.families=[free_fall,dam_break,tank]" shard=$s output=data/s13_shard$s.h5 \
    progress=false hydra.run.dir="$OUT/generate/shard$s"
  paths="$paths,data/s13_shard$s.h5"
done
paths="[${paths:1}]"
best() { ls "$OUT/$1"/checkpoints/best-*.ckpt | tail -1; }
nets="{"
for p in $POINTS; do
  n=${p%%:*}; e=${p##*:}; name=sims$(printf %02d "$n")
  if has train && [ ! -f "$OUT/$name/metrics.json" ]; then
    rm -rf "${OUT:?}/$name"
    $PY/neuroflip-train "data.path=$paths" data.train_sims=$n model.units=frame \
      data.p_prev_noise=0.1 model.lr_schedule=cosine \
      callbacks.model_checkpoint.monitor=val/rel_residual trainer.max_epochs=$e \
      +trainer.limit_val_batches=$VAL_FRAMES trainer.enable_progress_bar=false seed=0 \
      hydra.run.dir="$OUT/$name"
  fi
  [ -f "$OUT/$name/metrics.json" ] && nets="$nets$name: $(best $name), "
done
nets="${nets%, }}"
if has table; then
  $PY/neuroflip-bench task=loop "+loop.networks=$nets" "loop.mass_fix=[false]" \
    "loop.only=[dam_obstacles_off,dam_obstacles_on]" loop.test_data=data/s13_shard0.h5 \
    hydra.run.dir="$OUT/table"
fi
if has figure; then
  $PY/python - "$OUT" <<'PY'
import json, sys
from pathlib import Path

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
import yaml

out = Path(sys.argv[1])
loop = json.loads((out / "table" / "loop.json").read_text())
pts = []
for name in sorted({r["network"] for r in loop["runs"]} - {"pcg"}):  # the table's networks
    m = json.loads((out / name / "metrics.json").read_text())
    runs = {r["scene"]: r for r in loop["runs"] if r["network"] == name}
    epochs = yaml.safe_load((out / name / ".hydra" / "config.yaml").read_text())
    pts.append((m["hparams"]["train_samples"], loop["test_residual"].get(name),
                runs["dam_obstacles_off"], runs["dam_obstacles_on"],
                m["hparams"]["train_sims"], epochs["trainer"]["max_epochs"]))
pcg = {r["scene"]: r["drift"] for r in loop["runs"] if r["network"] == "pcg"}
fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
n = [p[0] / 1e6 for p in pts]
ax[0].plot(n, [p[1] for p in pts], "o-")
ax[0].set(xscale="log", xlabel="training samples (M)", ylabel="test rel. residual (s13 test)",
          title="test residual (PCG's states)")
off_ok = [(x, 100 * p[2]["drift"]) for x, p in zip(n, pts) if p[2]["status"] == "ok"]
ax[1].plot(*zip(*off_ok), "o-", label="correction off")
for x, p in zip(n, pts):
    if p[2]["status"] != "ok":
        ax[1].axvline(x, color="C0", lw=0.8, ls="--")
        ax[1].text(x, 40, " off: failed", rotation=90, fontsize=7, color="C0")
on = [(x, 100 * p[3]["drift"]) for x, p in zip(n, pts) if p[3]["status"] == "ok"]
if on:
    ax[1].plot(*zip(*on), "s-", label="correction on")
for x, p in zip(n, pts):
    if p[3]["status"] != "ok":
        ax[1].axvline(x, color="0.8", lw=0.8)
        ax[1].text(x, 2, " on: failed", rotation=90, fontsize=7, color="0.4")
ax[1].axhline(100 * pcg["dam_obstacles_off"], color="k", ls="--", lw=0.8, label="PCG off")
ax[1].axhline(100 * pcg["dam_obstacles_on"], color="k", ls=":", lw=0.8, label="PCG on")
ax[1].set(xscale="log", xlabel="training samples (M)", ylabel="max |V/V0 - 1| (%)",
          title="in the loop: dam_obstacles R=48, 200 frames")
ax[1].legend(fontsize=7)
fig.suptitle("data-scale curve, ~117 M samples seen per point (epochs x samples; the "
             "smallest 30 epochs) (bash scripts/data_scale.sh)", fontsize=9)
fig.tight_layout()
fig.savefig("docs/figures/issue13_data_scale.png", dpi=110)
rows = ["| training sims | samples | epochs | test rel. residual | drift off | drift on |",
        "|---|---|---|---|---|---|"]
for p in pts:
    off = f"{100 * p[2]['drift']:.1f}%" if p[2]["status"] == "ok" else p[2]["status"]
    on = f"{100 * p[3]['drift']:.1f}%" if p[3]["status"] == "ok" else p[3]["status"]
    rows.append(f"| {p[4]} | {p[0] / 1e6:.1f} M | {p[5]} | {p[1]:.3f} | {off} | {on} |")
Path("docs/figures/issue13_data_scale.md").write_text("\n".join(rows) + "\n")
print("\n".join(rows))
PY
fi
