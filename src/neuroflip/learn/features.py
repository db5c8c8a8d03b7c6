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
from numba import njit, prange

from neuroflip.sim.grid import SOLID

VARIANTS = {"beta": 19, "beta1": 30, "beta2": 28}
# raw fields each variant reads from a frame record
NEEDS = {"beta": ("flags", "p_prev", "div"),
         "beta1": ("flags", "p_prev", "div", "phi", "u_star"),
         "beta2": ("flags", "p_prev", "div", "phi", "u_star", "u_prev")}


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


@njit(parallel=True, cache=True)
def _features(code, cells, flags, p_prev, div, phi, u_star, u_prev, out):
    nx, ny, nz = flags.shape
    for c in prange(cells.shape[0]):
        i, j, k = cells[c, 0], cells[c, 1], cells[c, 2]
        out[c, 0] = p_prev[i, j, k]
        for d in range(6):
            a = i + (d == 1) - (d == 0)
            b = j + (d == 3) - (d == 2)
            e = k + (d == 5) - (d == 4)
            inside = 0 <= a < nx and 0 <= b < ny and 0 <= e < nz
            if inside:
                out[c, 1 + 3 * d] = p_prev[a, b, e]
                out[c, 2 + 3 * d] = div[a, b, e]
                out[c, 3 + 3 * d] = 1.0 if flags[a, b, e] == SOLID else 0.0
            else:  # beyond the crop: SOLID
                out[c, 1 + 3 * d] = 0.0
                out[c, 2 + 3 * d] = 0.0
                out[c, 3 + 3 * d] = 1.0
            if code > 0:
                out[c, 21 + d] = phi[min(max(a, 0), nx - 1), min(max(b, 0), ny - 1),
                                     min(max(e, 0), nz - 1)]
        if code == 0:
            continue
        out[c, 19] = div[i, j, k]
        out[c, 20] = phi[i, j, k]
        if code == 1:
            out[c, 27] = u_star[0, i, j, k]
            out[c, 28] = u_star[1, i, j, k]
            out[c, 29] = u_star[2, i, j, k]
        else:
            s2 = u_star[0, i, j, k] ** 2 + u_star[1, i, j, k] ** 2 + u_star[2, i, j, k] ** 2
            p2 = u_prev[0, i, j, k] ** 2 + u_prev[1, i, j, k] ** 2 + u_prev[2, i, j, k] ** 2
            out[c, 27] = s2 - p2


_CODES = {"beta": 0, "beta1": 1, "beta2": 2}
_EMPTY3 = np.zeros((1, 1, 1), np.float32)
_EMPTY4 = np.zeros((3, 1, 1, 1), np.float32)


def _f32(a, empty):
    return empty if a is None else np.ascontiguousarray(a, dtype=np.float32)


def build_features(variant, cells, fields):
    """float32 (n, dim) features of the cells (n, 3) (crop coordinates) from crop fields
    (``flags``, ``p_prev``, ``div``, and ``phi``, ``u_star``, ``u_prev`` as the variant needs)."""
    check_variant(variant)
    code = _CODES[variant]
    out = np.empty((len(cells), VARIANTS[variant]), np.float32)
    _features(code, np.ascontiguousarray(cells, dtype=np.int64),
              np.ascontiguousarray(fields["flags"], dtype=np.uint8),
              _f32(fields["p_prev"], _EMPTY3), _f32(fields["div"], _EMPTY3),
              _f32(fields.get("phi") if code else None, _EMPTY3),
              _f32(fields.get("u_star") if code else None, _EMPTY4),
              _f32(fields.get("u_prev") if code == 2 else None, _EMPTY4), out)
    return out
