"""The Pareto bench's outputs: pareto.csv, pareto.md, one plot per measure
(pareto_<measure>.png, with the Pareto front as a grey staircase) and TensorBoard hparams
and figures; the rows are those of ``neuroflip.bench.pareto``."""

from __future__ import annotations

import csv
import math

from neuroflip.io.runs import copy_outputs, write_tensorboard_figures

MEASURES = [  # key, axis label, x key
    ("residual", "relative residual ||d - Lp|| / ||d||", "ms_systems"),
    ("div_mean_abs", "mean |div u| after projection (1/s)", "ms_systems"),
    ("volume_drift", "volume drift max |V/V0 - 1| in the loop", "ms_loop"),
    ("volume_error", "max |V/V0 - V_ref/V0| against the PCG 1e-8 run", "ms_loop"),
    ("pressure_error", "pressure error ||p - p_ref|| / ||p_ref||", "ms_systems"),
]


def pareto_front(xs, ys):
    """Indices of the points no other point beats on both axes, by increasing x."""
    pts = sorted((x, y, i) for i, (x, y) in enumerate(zip(xs, ys))
                 if math.isfinite(x) and math.isfinite(y))
    front, best = [], math.inf
    for _x, y, i in pts:
        if y < best:
            front.append(i)
            best = y
    return front


def plot_measure(rows, key, ylabel, xkey, title, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8.6, 4.6), dpi=120)
    families = list(dict.fromkeys(r["family"] for r in rows))
    palette = list(plt.get_cmap("tab10").colors) + list(plt.get_cmap("Dark2").colors)
    markers = "os^vDP*Xhp<>d"

    def cmap(i):
        return palette[i % len(palette)]

    if "\n" in title and xkey != "ms_loop":  # the loop's line belongs to the loop's plots
        title = title.split("\n")[0]
    for i, fam in enumerate(families):
        rs = [r for r in rows if r["family"] == fam and math.isfinite(r[key])
              and math.isfinite(r[xkey]) and r[key] > 0]
        if not rs:
            continue
        x = [r[xkey] for r in rs]
        y = [r[key] for r in rs]
        ax.plot(x, y, marker=markers[i % len(markers)], ms=5, lw=1, color=cmap(i),
                label=fam, ls="-" if len(rs) > 1 else "none")
        for r in rs:
            if r["setting"]:
                ax.annotate(r["setting"].split("=")[-1], (r[xkey], r[key]), fontsize=6,
                            xytext=(3, 2), textcoords="offset points", color=cmap(i))
    ok = [r for r in rows if r[key] > 0]
    front = pareto_front([r[xkey] for r in ok], [r[key] for r in ok])
    if front:
        fx = [ok[i][xkey] for i in front]
        fy = [ok[i][key] for i in front]
        ax.step(fx, fy, where="post", color="grey", lw=2.5, alpha=0.35, zorder=0,
                label="Pareto front")
    failed = [r["label"] for r in rows if not math.isfinite(r[key])]
    if failed:
        ax.text(0.01, 0.01, "not shown (failed / no value): " + ", ".join(failed),
                transform=ax.transAxes, fontsize=6, va="bottom", wrap=True)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("pressure solve, ms per frame" + (" (in the loop)" if xkey == "ms_loop"
                                                     else " (identical systems)"))
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path)
    return fig


CSV_KEYS = ["family", "setting", "label", "ms_systems", "ms_per_solve", "iterations",
            "residual", "div_mean_abs", "pressure_error", "ms_loop", "ms_loop_step", "volume_drift",
            "volume_error",
            "volume_ratio_final", "loop_frames", "loop_status", "corrections", "fallbacks"]


def write_outputs(rows, p, title, run_dir):
    with open(run_dir / "pareto.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_KEYS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    head = ("| solver | setting | solve ms/frame | residual | mean div (1/s) | p error | "
            "loop solve ms/frame | loop step ms/frame | volume drift | volume vs ref | loop |")
    lines = [title.replace("\n", "; "), "", head, "|" + "---|" * 11]
    for r in rows:
        lines.append(f"| {r['family']} | {r['setting']} | {r['ms_systems']:.2f} | "
                     f"{r['residual']:.2e} | {r['div_mean_abs']:.2e} | "
                     f"{r['pressure_error']:.2e} | {r.get('ms_loop', float('nan')):.2f} | "
                     f"{r.get('ms_loop_step', float('nan')):.1f} | "
                     f"{r.get('volume_drift', float('nan')):.4f} | "
                     f"{r.get('volume_error', float('nan')):.4f} | {r.get('loop_status', '-')} |")
    (run_dir / "pareto.md").write_text("\n".join(lines) + "\n")
    figs = {}
    for key, ylabel, xkey in MEASURES:
        if xkey == "ms_loop" and not p.loop:
            continue
        figs[key] = plot_measure(rows, key, ylabel, xkey, title, run_dir / f"pareto_{key}.png")
    if p.tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        for r in rows:
            w = SummaryWriter(str(run_dir / "tb" / r["label"].replace(" ", "_")))
            metrics = {f"pareto/{k}": float(r[k]) for k in CSV_KEYS
                       if isinstance(r.get(k), float) and math.isfinite(r[k])}
            w.add_hparams({"family": r["family"], "setting": r["setting"] or "-"}, metrics,
                          run_name=".")
            w.close()
        write_tensorboard_figures(run_dir / "tb" / "figures", "pareto", figs)
    import matplotlib.pyplot as plt

    for fig in figs.values():
        plt.close(fig)
    if p.figures_dir:
        copy_outputs(run_dir, ["pareto.md", "pareto.csv"] + [f"pareto_{k}.png" for k in figs],
                     p.figures_dir)
        print(f"copied the Pareto table and plots to {p.figures_dir}/")
