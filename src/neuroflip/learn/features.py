"""Feature vectors of the paper (Eq. 4 and 10) over a FLUID cell and its six neighbours.

One implementation, used by training (on frame records) and by the in-the-loop
solver (on the simulator's Poisson system): both hand over the same crop of the
grid (the active box) with p_prev, div (d_hat), phi (phi_hat), u_star and u_prev
(u_til), all dimensionless, and the FLUID cells' crop coordinates.

- beta (19):   p_prev_0, and per neighbour i: p_prev_i, div_i, O_i (1 = SOLID)
- beta1 (30):  beta, div_0, phi_0..phi_6, u_star_0 (3 components)
- beta2 (28):  beta, div_0, phi_0..phi_6, |u_star_0|^2 - |u_prev_0|^2
- beta2r (36): beta2, then the residual of p_prev on this step's system at the cell and
  its six neighbours (r = d_hat - L p_prev; 0 where the neighbour is not FLUID) and the
  cell's diagonal (its coupling, ghost-fluid terms included). Not the paper's: the
  residual is what an iterative solver's step reads, and beta2's inputs give it only at
  the cell and only through the ghost terms the network would have to learn from phi;
  with ``model.target=delta`` the network then predicts the change of p_prev that removes
  it (see learn/model.py).

Neighbours are ordered i-1, i+1, j-1, j+1, k-1, k+1. Beyond the crop counts as
SOLID (O = 1, p_prev = div = 0, phi repeated from the edge), as DESIGN.md says
of cells outside the grid.

``build_features_live`` is the in-the-loop path: the same features, read in one pass
straight from the simulator's own grids (``PoissonSystem.live``: p_prev, phi, flags, the
face velocities before and after the forces) and the system's d_hat, with nothing
cropped, cast or cell-centred beforehand; it gives ``build_features``'s values on the
system's box fields bit for bit (tested): the network in the loop is chaotic enough that
a difference in the last float32 bit changes a dam break's trajectory after ~20 frames.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from neuroflip.sim.grid import SOLID

VARIANTS = {"beta": 19, "beta1": 30, "beta2": 28, "beta2r": 36}
# raw fields each variant reads from a frame record
NEEDS = {"beta": ("flags", "p_prev", "div"),
         "beta1": ("flags", "p_prev", "div", "phi", "u_star"),
         "beta2": ("flags", "p_prev", "div", "phi", "u_star", "u_prev")}
NEEDS["beta2r"] = NEEDS["beta2"]
# variants that read the step's operator too (its residual columns start at RESIDUAL_COL)
RESIDUAL = frozenset({"beta2r"})
RESIDUAL_COL = 28


def feature_names(variant):
    names = ["p_prev_0"]
    for i in range(1, 7):
        names += [f"p_prev_{i}", f"div_{i}", f"O_{i}"]
    if variant == "beta":
        return names
    names += ["div_0"] + [f"phi_{i}" for i in range(7)]
    if variant == "beta1":
        return names + ["u_star_x", "u_star_y", "u_star_z"]
    names.append("d_speed2")
    if variant in RESIDUAL:
        names += [f"r_prev_{i}" for i in range(7)] + ["diag_0"]
    return names


def check_variant(variant):
    if variant not in VARIANTS:
        raise ValueError(f"features={variant!r}: one of {sorted(VARIANTS)}")


@njit(inline="always", cache=True)
def _neighbour(i, j, k, d):
    """Neighbour d of cell (i, j, k), in the order i-1, i+1, j-1, j+1, k-1, k+1."""
    return i + (d == 1) - (d == 0), j + (d == 3) - (d == 2), k + (d == 5) - (d == 4)


@njit(parallel=True, cache=True)
def _features(code, cells, flags, p_prev, div, phi, u_star, u_prev, out):
    nx, ny, nz = flags.shape
    for c in prange(cells.shape[0]):
        i, j, k = cells[c, 0], cells[c, 1], cells[c, 2]
        out[c, 0] = p_prev[i, j, k]
        for d in range(6):
            a, b, e = _neighbour(i, j, k, d)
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


_CODES = {"beta": 0, "beta1": 1, "beta2": 2, "beta2r": 2}


@njit(inline="always", cache=True)
def _stencil_residual(pp, nbr, diag, d_hat, c):
    """d_hat - L pp at FLUID cell c, in float64 (pp's values promoted)."""
    s = -diag[c] * pp[c]
    for d in range(6):
        m = nbr[c, d]
        if m >= 0:
            s += pp[m]
    return d_hat[c] - s


@njit(cache=True)
def _residual_columns(pp, nbr, diag, d_hat, col, r, out):
    """out[:, col:col+8] = the residual r = d_hat - L pp at each cell and its six
    neighbours (0 where not FLUID), and diag; pp, d_hat, diag per FLUID cell, r scratch."""
    n = pp.shape[0]
    for c in range(n):
        r[c] = _stencil_residual(pp, nbr, diag, d_hat, c)
    for c in range(n):
        out[c, col] = r[c]
        for d in range(6):
            m = nbr[c, d]
            out[c, col + 1 + d] = r[m] if m >= 0 else 0.0
        out[c, col + 7] = diag[c]


def residual_columns(out, p_prev, nbr, diag, d_hat):
    """Fill beta2r's residual columns of ``out`` (n, 36) in place: p_prev, diag, d_hat per
    FLUID cell in the order of ``nbr``'s rows. p_prev is read as float32 (as a frame record
    stores it) and the residual formed in float64, in training and in the loop alike."""
    pp = np.asarray(p_prev, dtype=np.float32).astype(np.float64)
    r = np.empty(len(pp))
    _residual_columns(pp, np.ascontiguousarray(nbr), np.ascontiguousarray(diag, np.float64),
                      np.ascontiguousarray(d_hat, np.float64), RESIDUAL_COL, r, out)
    return out
_EMPTY3 = np.zeros((1, 1, 1), np.float32)
_EMPTY4 = np.zeros((3, 1, 1, 1), np.float32)


def _f32(a, empty):
    return empty if a is None else np.ascontiguousarray(a, dtype=np.float32)


def build_features(variant, cells, fields, operator=None):
    """float32 (n, dim) features of the cells (n, 3) (crop coordinates) from crop fields
    (``flags``, ``p_prev``, ``div``, and ``phi``, ``u_star``, ``u_prev`` as the variant needs);
    ``operator`` = (nbr, diag, d_hat) of the cells' system, for the residual variants."""
    check_variant(variant)
    if variant in RESIDUAL and operator is None:
        raise ValueError(f"features={variant!r} needs the step's operator (nbr, diag, d_hat)")
    code = _CODES[variant]
    out = np.empty((len(cells), VARIANTS[variant]), np.float32)
    _features(code, np.ascontiguousarray(cells, dtype=np.int64),
              np.ascontiguousarray(fields["flags"], dtype=np.uint8),
              _f32(fields["p_prev"], _EMPTY3), _f32(fields["div"], _EMPTY3),
              _f32(fields.get("phi") if code else None, _EMPTY3),
              _f32(fields.get("u_star") if code else None, _EMPTY4),
              _f32(fields.get("u_prev") if code == 2 else None, _EMPTY4), out)
    if variant in RESIDUAL:
        c = np.asarray(cells)
        pp = np.asarray(fields["p_prev"])[c[:, 0], c[:, 1], c[:, 2]] if len(c) else np.zeros(0)
        residual_columns(out, pp, *operator)
    return out


@njit(parallel=True, cache=True)
def _features_live(code, cells, nbr, lo, hi, d_hat, flags, p_prev, phi, u, v, w, uo, vo, wo,
                   scale, out):
    """``_features`` from the grids: cells are grid coordinates, the crop is [lo, hi),
    nbr the FLUID neighbours' rows (-1 elsewhere: d_hat is 0 there), and u_star / u_prev
    the face-averaged (u, v, w) / (uo, vo, wo) times ``scale`` (dt / dx)."""
    for c in prange(cells.shape[0]):
        i, j, k = cells[c, 0], cells[c, 1], cells[c, 2]
        out[c, 0] = p_prev[i, j, k]
        for d in range(6):
            a, b, e = _neighbour(i, j, k, d)
            if lo[0] <= a < hi[0] and lo[1] <= b < hi[1] and lo[2] <= e < hi[2]:
                out[c, 1 + 3 * d] = p_prev[a, b, e]
                m = nbr[c, d]
                out[c, 2 + 3 * d] = d_hat[m] if m >= 0 else 0.0
                out[c, 3 + 3 * d] = 1.0 if flags[a, b, e] == SOLID else 0.0
            else:  # beyond the crop: SOLID
                out[c, 1 + 3 * d] = 0.0
                out[c, 2 + 3 * d] = 0.0
                out[c, 3 + 3 * d] = 1.0
            if code > 0:
                out[c, 21 + d] = phi[min(max(a, lo[0]), hi[0] - 1),
                                     min(max(b, lo[1]), hi[1] - 1),
                                     min(max(e, lo[2]), hi[2] - 1)]
        if code == 0:
            continue
        out[c, 19] = d_hat[c]
        out[c, 20] = phi[i, j, k]
        sx = 0.5 * (u[i + 1, j, k] + u[i, j, k]) * scale
        sy = 0.5 * (v[i, j + 1, k] + v[i, j, k]) * scale
        sz = 0.5 * (w[i, j, k + 1] + w[i, j, k]) * scale
        if code == 1:
            out[c, 27] = sx
            out[c, 28] = sy
            out[c, 29] = sz
        else:  # in float32 from float32 components, exactly as _features on the crops
            px = np.float32(0.5 * (uo[i + 1, j, k] + uo[i, j, k]) * scale)
            py = np.float32(0.5 * (vo[i, j + 1, k] + vo[i, j, k]) * scale)
            pz = np.float32(0.5 * (wo[i, j, k + 1] + wo[i, j, k]) * scale)
            qx, qy, qz = np.float32(sx), np.float32(sy), np.float32(sz)
            s2 = qx ** 2 + qy ** 2 + qz ** 2
            p2 = px ** 2 + py ** 2 + pz ** 2
            out[c, 27] = s2 - p2


def build_features_live(variant, system, out=None):
    """float32 (n, dim) features of a system's FLUID cells from the simulator's grids
    (``system.live``); ``out``, a preallocated array of at least n rows, is filled and
    returned (its first n rows)."""
    check_variant(variant)
    g = system.live
    n = system.n
    dim = VARIANTS[variant]
    if out is None or out.shape[0] < n or out.shape[1] != dim:
        out = np.empty((n, dim), np.float32)
    out = out[:n]
    u, v, w = g["u"]
    uo, vo, wo = g["u_old"]
    _features_live(_CODES[variant], system.cells, system.nbr, system.lo, system.hi,
                   system.d_hat, g["flags"], g["p_prev"], g["phi"], u, v, w, uo, vo, wo,
                   float(system.dt / system.dx), out)
    if variant in RESIDUAL:
        residual_columns(out, system.from_grid(g["p_prev"]), system.nbr, system.diag,
                         system.d_hat)
    return out


# --- model.target=local in the loop: its 21 inputs straight from the system --------------
# The layers of a ``local`` network read only beta2r's residual columns (over their rms)
# and its geometry (learn/model.py: LOCAL_R, LOCAL_GEOMETRY), and the skip adds p_prev_0
# back: 22 of the 36 columns. Building all 36, scaling the pressure-like ones (to_units)
# and gathering the 21 (local_inputs) cost 5.3 ms at R = 80, the kernel below 0.6.

LOCAL_PHI_COL = 13  # local input columns: 0-6 the residual / its rms, 7-12 O_1..O_6,
#                     13-19 phi_0..phi_6, 20 diag_0


@njit(inline="always", cache=True)
def _solid_or_beyond(flags, q, inside):
    """O of the cell at flat offset q of ``flags``: 1 where SOLID or beyond the crop (not
    ``inside``), else 0."""
    if not inside:
        return np.float32(1.0)
    return np.float32(1.0) if flags[q] == SOLID else np.float32(0.0)


@njit(inline="always", cache=True)
def local_cell_raw(c, cells, nbr, lo, hi, ff, pf, ny, nz, r, diag, dst, base, stride):
    """FLUID cell c's 21 ``local`` inputs into dst[base + column * stride], the seven
    residuals not yet divided by the cell's scale; returns their sum of squares (float32,
    in column order). ``local_cell`` is this, then ``local_scale`` and the divisions.
    r: the residual of every cell (in network units); ff, pf: the flat flags and phi of
    an (., ny, nz) grid, read at unsigned offsets (numba checks every signed index for
    wraparound: 0.22 against 0.12 ms for the inputs at R = 80)."""
    i, j, k = np.int64(cells[c, 0]), np.int64(cells[c, 1]), np.int64(cells[c, 2])
    l0, l1, l2, h0, h1, h2 = lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]
    s0, s1, one = np.uint64(ny * nz), np.uint64(nz), np.uint64(1)
    q = np.uint64((i * ny + j) * nz + k)
    r0 = r[c]
    ss = r0 * r0
    dst[base] = r0
    for d in range(6):
        m = nbr[c, d]
        rd = r[np.uint64(m)] if m >= 0 else np.float32(0.0)
        dst[base + (1 + d) * stride] = rd
        ss += rd * rd
    # the six neighbours unrolled (a loop over d through _neighbour ran 2x slower); a
    # cell of the crop is inside it, so only the coordinate that moves is checked
    dst[base + 7 * stride] = _solid_or_beyond(ff, q - s0, i > l0)
    dst[base + 8 * stride] = _solid_or_beyond(ff, q + s0, i + 1 < h0)
    dst[base + 9 * stride] = _solid_or_beyond(ff, q - s1, j > l1)
    dst[base + 10 * stride] = _solid_or_beyond(ff, q + s1, j + 1 < h1)
    dst[base + 11 * stride] = _solid_or_beyond(ff, q - one, k > l2)
    dst[base + 12 * stride] = _solid_or_beyond(ff, q + one, k + 1 < h2)
    f = base + (LOCAL_PHI_COL + 1) * stride  # phi beyond the crop: the edge's (the cell's)
    dst[f] = pf[q - s0] if i > l0 else pf[q]
    dst[f + stride] = pf[q + s0] if i + 1 < h0 else pf[q]
    dst[f + 2 * stride] = pf[q - s1] if j > l1 else pf[q]
    dst[f + 3 * stride] = pf[q + s1] if j + 1 < h1 else pf[q]
    dst[f + 4 * stride] = pf[q - one] if k > l2 else pf[q]
    dst[f + 5 * stride] = pf[q + one] if k + 1 < h2 else pf[q]
    dst[base + LOCAL_PHI_COL * stride] = pf[q]
    dst[base + 20 * stride] = diag[c]
    return ss


@njit(inline="always", cache=True)
def local_scale(ss, floor):
    """The ``local`` inputs' residual scale from their sum of squares: the rms over the
    cell and its six neighbours, + floor (float32)."""
    return np.sqrt(ss / np.float32(7.0)) + floor


@njit(inline="always", cache=True)
def local_cell(c, cells, nbr, lo, hi, ff, pf, ny, nz, pp, diag, r, inv_scale, floor, dst,
               base, stride):
    """FLUID cell c's 21 ``local`` inputs into dst[base + column * stride] (a row of the
    (n, 21) inputs, or a column of a feature-major block); returns (lscale, p0).
    ``local_cell_raw``, then its seven residuals divided by ``local_scale``."""
    ss = local_cell_raw(c, cells, nbr, lo, hi, ff, pf, ny, nz, r, diag, dst, base, stride)
    sc = local_scale(ss, floor)
    for d in range(7):
        dst[base + d * stride] = dst[base + d * stride] / sc
    return sc, np.float32(pp[c]) * inv_scale


@njit(inline="always", cache=True)
def local_residual(pp, nbr, diag, d_hat, inv_scale, c):
    """The residual of p_prev at cell c in network units, as ``local_cell`` reads it."""
    return np.float32(_stencil_residual(pp, nbr, diag, d_hat, c)) * inv_scale


@njit(parallel=True, cache=True)
def _local_inputs_live(cells, nbr, lo, hi, flags, phi, pp, diag, d_hat, inv_scale, floor,
                       r, out, lscale, p0):
    """out (n, 21): the ``local`` network's inputs; lscale the residual's rms over the
    cell and its six neighbours (+ floor), p0 p_prev at the cell, both in network units.
    pp is p_prev per FLUID cell (float32, as a frame record stores it); the residual is
    formed in float64 and rounded to float32, then scaled in float32 (residual_columns
    then to_units, value for value)."""
    n = cells.shape[0]
    for c in prange(n):
        r[c] = local_residual(pp, nbr, diag, d_hat, inv_scale, c)
    ny, nz = flags.shape[1], flags.shape[2]
    ff, pf, of = flags.reshape(-1), phi.reshape(-1), out.reshape(-1)
    w = out.shape[1]
    for c in prange(n):
        lscale[c], p0[c] = local_cell(c, cells, nbr, lo, hi, ff, pf, ny, nz, pp, diag, r,
                                      inv_scale, floor, of, c * w, 1)


@njit(inline="always", cache=True)
def pressure_from_local(h, lscale, p0, scale):
    """(h * lscale + p0) * scale in float64: the ``local`` network's pressure from its
    layers' output h (network units; FoldedMLP's arithmetic, value for value)."""
    return (np.float64(h) * np.float64(lscale) + np.float64(p0)) * scale


@njit(parallel=True, cache=True)
def local_pressure(h, lscale, p0, scale, out):
    """out = (h * lscale + p0) * scale in float64: the ``local`` network's pressure from
    its layers' output h (network units; FoldedMLP's arithmetic, value for value)."""
    for c in prange(h.shape[0]):
        out[c] = pressure_from_local(h[c], lscale[c], p0[c], scale)
    return out


class LocalInputs:
    """The ``local`` network's inputs in the loop, in preallocated buffers that grow by a
    quarter when a step has more FLUID cells than any before."""

    DIM = 21

    def __init__(self, floor):
        self.floor = np.float32(floor)
        self._n = 0

    def _room(self, n):
        if n > self._n:
            self._n = m = int(n * 1.25) + 1
            self.x = np.empty((m, self.DIM), np.float32)
            self.r = np.empty(m, np.float32)
            self.lscale = np.empty(m, np.float32)
            self.p0 = np.empty(m, np.float32)

    def _args(self, system, scale, p_prev):
        """The kernels' leading arguments, through the residual's buffer."""
        n = system.n
        self._room(n)
        g = system.live
        pp = system.from_grid(g["p_prev"]) if p_prev is None else p_prev
        return (system.cells, system.nbr, system.lo, system.hi, g["flags"], g["phi"],
                np.asarray(pp, dtype=np.float32), np.ascontiguousarray(system.diag, np.float64),
                np.ascontiguousarray(system.d_hat, np.float64), np.float32(1.0 / scale),
                self.floor, self.r[:n])

    def __call__(self, system, scale, p_prev=None):
        """(inputs, lscale, p0) of a system's FLUID cells from its grids; ``p_prev`` (per
        FLUID cell) in place of the step's previous pressure where given; ``scale`` the
        network's unit (p_hat per unit)."""
        args = self._args(system, scale, p_prev)
        n = system.n
        x, lscale, p0 = self.x[:n], self.lscale[:n], self.p0[:n]
        _local_inputs_live(*args, x, lscale, p0)
        return x, lscale, p0

    def pressure(self, system, scale, cpu, p_prev=None):
        """The network's pressure (float64, per FLUID cell) with its inputs built block by
        block inside ``cpu``'s forward kernel (a ``cpu_mlp.CpuMLP``): ``local_pressure``
        of ``cpu`` on ``self(system, scale, p_prev)``, the same numbers, with no (n, 21)
        inputs written or read back."""
        return cpu.local_pressure(*self._args(system, scale, p_prev), float(scale),
                                  np.empty(system.n))
