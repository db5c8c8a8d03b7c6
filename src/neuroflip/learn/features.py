"""Feature vectors of the paper (Eq. 4 and 10) over a FLUID cell and its six neighbours.

One implementation, used by training (on frame records) and by the in-the-loop
solver (on the simulator's Poisson system): both hand over the same crop of the
grid (the active box) with p_prev, div (d_hat), phi (phi_hat), u_star and u_prev
(u_til), all dimensionless, and the FLUID cells' crop coordinates.

- beta (19):   p_prev_0, and per neighbour i: p_prev_i, div_i, O_i (1 = SOLID)
- beta1 (30):  beta, div_0, phi_0..phi_6, u_star_0 (3 components)
- beta2 (28):  beta, div_0, phi_0..phi_6, |u_star_0|^2 - |u_prev_0|^2

Neighbours are ordered i-1, i+1, j-1, j+1, k-1, k+1. Beyond the crop counts as
SOLID (O = 1, p_prev = div = 0, phi repeated from the edge), as DESIGN.md says
of cells outside the grid.
"""

from __future__ import annotations

import numpy as np

from neuroflip.sim.grid import SOLID

VARIANTS = {"beta": 19, "beta1": 30, "beta2": 28}
# raw fields each variant reads from a frame record
NEEDS = {"beta": ("flags", "p_prev", "div"),
         "beta1": ("flags", "p_prev", "div", "phi", "u_star"),
         "beta2": ("flags", "p_prev", "div", "phi", "u_star", "u_prev")}
_OFF = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]])


def feature_names(variant):
    names = ["p_prev_0"]
    for i in range(1, 7):
        names += [f"p_prev_{i}", f"div_{i}", f"O_{i}"]
    if variant == "beta":
        return names
    names += ["div_0"] + [f"phi_{i}" for i in range(7)]
    if variant == "beta1":
        return names + ["u_star_x", "u_star_y", "u_star_z"]
    return names + ["d_speed2"]


def check_variant(variant):
    if variant not in VARIANTS:
        raise ValueError(f"features={variant!r}: one of {sorted(VARIANTS)}")


def build_features(variant, cells, fields):
    """float32 (n, dim) features of the cells (n, 3) (crop coordinates) from crop fields."""
    check_variant(variant)
    flags = fields["flags"]
    pad = 1
    flags_p = np.pad(flags, pad, constant_values=SOLID)
    p_prev = np.pad(np.asarray(fields["p_prev"], np.float32), pad)
    div = np.pad(np.asarray(fields["div"], np.float32), pad)
    c = np.asarray(cells, np.int64) + pad
    n = c.shape[0]
    dim = VARIANTS[variant]
    out = np.empty((n, dim), np.float32)
    ci, cj, ck = c[:, 0], c[:, 1], c[:, 2]
    out[:, 0] = p_prev[ci, cj, ck]
    for d, (a, b, e) in enumerate(_OFF):
        ni, nj, nk = ci + a, cj + b, ck + e
        out[:, 1 + 3 * d] = p_prev[ni, nj, nk]
        out[:, 2 + 3 * d] = div[ni, nj, nk]
        out[:, 3 + 3 * d] = flags_p[ni, nj, nk] == SOLID
    if variant == "beta":
        return out
    phi = np.pad(np.asarray(fields["phi"], np.float32), pad, mode="edge")
    out[:, 19] = div[ci, cj, ck]
    out[:, 20] = phi[ci, cj, ck]
    for d, (a, b, e) in enumerate(_OFF):
        out[:, 21 + d] = phi[ci + a, cj + b, ck + e]
    us = np.asarray(fields["u_star"], np.float32)
    ui, uj, uk = ci - pad, cj - pad, ck - pad
    if variant == "beta1":
        out[:, 27:30] = us[:, ui, uj, uk].T
        return out
    up = np.asarray(fields["u_prev"], np.float32)
    out[:, 27] = (us[:, ui, uj, uk] ** 2).sum(axis=0) - (up[:, ui, uj, uk] ** 2).sum(axis=0)
    return out
