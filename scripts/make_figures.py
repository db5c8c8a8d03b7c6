"""Collect the reproduction's runs into the figures and tables under docs/figures/.

    python scripts/make_figures.py outputs/reproduce/small docs/figures
"""

import csv
import json
import shutil
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from neuroflip.viz.curves import plot_curves  # noqa: E402

src, dst = Path(sys.argv[1]), Path(sys.argv[2])
dst.mkdir(parents=True, exist_ok=True)
ev = src / "eval"


def series(run):
    out = {}
    for d in sorted((ev / run).iterdir()):
        if (d / "metrics.csv").is_file():
            out[d.name] = list(csv.DictReader(open(d / "metrics.csv")))[1:]
    order = ["pcg"] + [k for k in out if k != "pcg"]
    return {k: out[k] for k in order if k in out}


def panels(run, keys, path, title):
    s = series(run)
    fig, axes = plt.subplots(1, len(keys), figsize=(6 * len(keys), 3.6), dpi=120)
    for ax, (key, ylabel, logy) in zip(axes if len(keys) > 1 else [axes], keys):
        plot_curves(s, key, ylabel, ax=ax, logy=logy, title=title)
    fig.tight_layout()
    fig.savefig(dst / path)
    plt.close(fig)


DIV = ("div_mean_abs", "mean |div u| (1/s)", True)
VOL = ("volume_ratio", "volume / initial", False)
KE = ("kinetic_energy", "kinetic energy (J)", False)

shutil.copy(ev / "fig5" / "renders.png", dst / "fig5_renders.png")
panels("fig5", [DIV, VOL], "fig5_curves.png", "ball_hits_surface: L_p only vs L_p + L_d")
panels("fig6_7", [DIV], "fig6_divergence.png", "dam_obstacles: beta1* vs beta2* vs PCG")
panels("fig6_7", [VOL], "fig7_volume.png", "dam_obstacles: beta1* vs beta2* vs PCG")
for d in sorted(ev.glob("fig6_7_r*")):  # Figs. 6-7 again at the paper's resolution
    R = d.name.split("_r")[-1]
    title = f"dam_obstacles R={R}: beta1* vs beta2* vs PCG"
    panels(d.name, [DIV], f"fig6_divergence_r{R}.png", title)
    panels(d.name, [VOL], f"fig7_volume_r{R}.png", title)
panels("fig13", [DIV, VOL], "fig13_reciprocating_tank.png", "reciprocating tank")
fig, axes = plt.subplots(1, 3, figsize=(18, 3.6), dpi=120)
for ax, s in zip(axes, ("two_balls", "dam_break", "pour_steps")):
    plot_curves(series(f"fig14_{s}"), *KE[:2], ax=ax, title=s)
fig.tight_layout()
fig.savefig(dst / "fig14_kinetic_energy.png")
plt.close(fig)
shutil.copy(ev / "linear_relu" / "renders.png", dst / "linear_relu_renders.png")
panels("linear_relu", [DIV, VOL], "linear_relu_curves.png", "two_balls: ReLU vs linear")

# scale expansion: volume and divergence of each network against PCG at 1x, 2x, 3x
rows = []
for d in sorted(ev.glob("scale_*")):
    summ = json.load(open(d / "summary.json"))
    cfg = summ["config"]
    by = {s["solver"]: s for s in summ["solvers"]}
    kind = "fixed dx (larger domain)" if "fixed" in d.name else "same domain, finer dx"
    if d.name.endswith("_1"):
        kind = "training resolution"
    for net in (k for k in by if k != "pcg"):
        rows.append({"run": d.name, "kind": kind, "net": net, "scale": cfg.get("scale", 1),
                     "resolution": cfg["resolution"],
                     "pcg_div": by["pcg"]["div_mean_abs"], "nn_div": by[net]["div_mean_abs"],
                     "pcg_volume_final": by["pcg"]["volume_ratio_final"],
                     "nn_volume_final": by[net]["volume_ratio_final"],
                     "nn_volume_min": by[net]["volume_ratio_min"],
                     "pcg_solve_ms": by["pcg"]["solve_ms_per_frame"],
                     "nn_solve_ms": by[net]["solve_ms_per_frame"], "status": by[net]["status"]})
rows.sort(key=lambda r: (r["resolution"], r["kind"], r["net"]))
lines = ["| run | R | scale | network | mean div PCG | mean div NN | final volume PCG | "
         "final volume NN | min volume NN | solve ms PCG | solve ms NN | status |",
         "|" + "---|" * 12]
for r in rows:
    lines.append(f"| {r['kind']} | {r['resolution']} | {r['scale']} | {r['net']} | "
                 f"{r['pcg_div']:.3g} | {r['nn_div']:.3g} | {r['pcg_volume_final']:.3f} | "
                 f"{r['nn_volume_final']:.3f} | {r['nn_volume_min']:.3f} | "
                 f"{r['pcg_solve_ms']:.1f} | {r['nn_solve_ms']:.1f} | {r['status']} |")
(dst / "scale_expansion.md").write_text("\n".join(lines) + "\n")
fig, axes = plt.subplots(1, 2, figsize=(12, 3.6), dpi=120)
for d in sorted(ev.glob("scale_*")):
    s = series(d.name)
    for label, rs in s.items():
        f = [float(r["frame"]) for r in rs]
        ls = "--" if label == "pcg" else "-"
        axes[0].plot(f, [float(r["volume_ratio"]) for r in rs], ls, label=f"{d.name[6:]} {label}")
        axes[1].semilogy(f, [float(r["div_mean_abs"]) for r in rs], ls,
                         label=f"{d.name[6:]} {label}")
axes[0].set_ylabel("volume / initial")
axes[1].set_ylabel("mean |div u| (1/s)")
for ax in axes:
    ax.set_xlabel("frame")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, ncol=2)
fig.suptitle("scale expansion: dam_obstacles, network trained at the preset's resolution")
fig.tight_layout()
fig.savefig(dst / "scale_expansion.png")
plt.close(fig)

for name in ("table1.md", "table1.csv"):
    shutil.copy(src / "table1" / name, dst / name)
nn = json.load(open(src / "nn_speed" / "nn_speed.json"))
lines = [f"fp32 matmul peak measured here: {nn['peak_gflops']:.1f} GFLOP/s; the MLP costs "
         f"{nn['flops_per_cell']} FLOP per cell.", "",
         "| R | grid | FLUID cells | cold PCG ms | NN ms | NN speedup | features ns/cell | "
         "forward ns/cell | forward % of fp32 peak |", "|" + "---|" * 9]
for R, e in nn["resolutions"].items():
    lines.append(f"| {R} | {'x'.join(map(str, e['grid']))} | {e['cells']} | {e['pcg_ms']:.2f} | "
                 f"{e['nn_ms']:.2f} | {e['speedup']:.2f}x | {e['features_ns_per_cell']:.1f} | "
                 f"{e['forward_ns_per_cell']:.1f} | {100 * e['forward_fraction_of_peak']:.1f}% |")
(dst / "nn_speed.md").write_text("\n".join(lines) + "\n")
for name in ["fig5", "fig6_7", "fig13", "linear_relu"] + [d.name for d in ev.glob("fig6_7_r*")]:
    shutil.copy(ev / name / "comparison.md", dst / f"{name}_comparison.md")
print(f"figures in {dst}: {sorted(p.name for p in dst.iterdir())}")
