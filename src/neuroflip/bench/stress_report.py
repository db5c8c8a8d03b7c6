"""The stress suite's outputs: stress.md (one row per case) and stress_tank.png (the
reciprocating tank's volume and energy per solver)."""

from __future__ import annotations

import math


def write_table(rows, path):
    """stress.md from the judged rows; returns its text."""
    head = ("| case | solver | R | frames | volume ratio min..max | KE / bound | "
            "max speed / bound | max Courant | guard corrections | result |")
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        vol = (f"{r['volume_min']:.3f}..{r['volume_max']:.3f}"
               if math.isfinite(r["volume_min"]) else "-")
        res = r["verdict"] + ("" if not r["problems"] + r["notes"] else
                              ": " + "; ".join(r["problems"] + r["notes"]))
        lines.append(f"| {r['what']} | {r['solver']} | {r['resolution']} | {r['frames']} | "
                     f"{vol} | {r['energy_over_bound']:.3f} | {r['speed_over_bound']:.3f} | "
                     f"{r['courant_max']:.2f} | "
                     f"{r['corrections']} | {res} |")
    path.write_text("\n".join(lines) + "\n")
    return path.read_text()


def plot_tank(rows, path):
    """The tank cases' volume and kinetic energy curves, one line per solver."""
    import matplotlib.pyplot as plt

    from neuroflip.viz.curves import plot_curves

    series = {r["solver"]: next(iter(r["series"].values())) for r in rows
              if r["case"].startswith("tank_") and r["series"]}
    if not series:
        return
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), dpi=120)
    plot_curves(series, "volume_ratio", "volume / initial volume", ax=axes[0],
                title="reciprocating tank: volume")
    plot_curves(series, "kinetic_energy", "kinetic energy (J)", ax=axes[1],
                title="reciprocating tank: kinetic energy")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
