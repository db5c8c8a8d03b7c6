"""Liquid and obstacle shapes: validation, inside tests and voxelisation.

Every shape is a dict as in a scene file, in metres from the domain's min
corner. ``box``, ``sphere``, ``cylinder``, ``heightfield`` and ``wave`` (a
cosine free surface, for standing-wave tests) answer point queries; ``mesh``
(obstacles only) is voxelised at cell centres by ray parity over the triangles
the caller loaded (the simulator reads no files itself).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from neuroflip.sim.errors import ConfigError

AXES = {"x": 0, "y": 1, "z": 2}
LIQUID_SHAPES = ("box", "sphere", "cylinder", "heightfield", "wave")
OBSTACLE_SHAPES = ("box", "sphere", "cylinder", "heightfield", "mesh")


def _vec(shape, key, where, n=3, positive=False):
    if key not in shape:
        raise ConfigError(f"{where}.{key}", None, f"required for shape '{shape.get('shape')}'")
    v = shape[key]
    try:
        a = np.asarray([float(x) for x in v], dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}.{key}", v, f"a list of {n} numbers") from None
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ConfigError(f"{where}.{key}", v, f"a list of {n} finite numbers")
    if positive and np.any(a <= 0):
        raise ConfigError(f"{where}.{key}", v, "every entry > 0")
    return a


def _num(shape, key, where, positive=True, default=None):
    if key not in shape or shape[key] is None:
        if default is not None:
            return float(default)
        raise ConfigError(f"{where}.{key}", None, f"required for shape '{shape.get('shape')}'")
    try:
        x = float(shape[key])
    except (TypeError, ValueError):
        raise ConfigError(f"{where}.{key}", shape[key], "a number") from None
    if not np.isfinite(x) or (positive and x <= 0):
        raise ConfigError(f"{where}.{key}", shape[key], "a finite number > 0" if positive else
                          "a finite number")
    return x


def _heights(shape, where, load_array):
    if "heights" in shape and shape["heights"] is not None:
        try:
            h = np.asarray(shape["heights"], dtype=np.float64)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}.heights", shape["heights"],
                              "a 2-D list of numbers") from None
    elif "file" in shape:
        h = np.asarray(load_array(shape["file"], f"{where}.file"), dtype=np.float64)
    else:
        raise ConfigError(f"{where}.heights", None, "give 'heights' (2-D list) or 'file' (.npy)")
    if h.ndim != 2 or min(h.shape) < 2 or not np.all(np.isfinite(h)):
        raise ConfigError(f"{where}.heights", f"array of shape {h.shape}",
                          "a finite 2-D array with at least 2x2 samples (x by z)")
    return h


def parse_shape(shape, where, extent, kinds, loaders):
    """Validate one shape dict; returns a normalised dict with numpy arrays."""
    if not isinstance(shape, dict) or "shape" not in shape:
        raise ConfigError(where, shape, "a mapping with a 'shape' key")
    kind = shape["shape"]
    if kind not in kinds:
        raise ConfigError(f"{where}.shape", kind, f"one of {list(kinds)}")
    out = {"shape": kind}
    if kind == "box":
        lo, hi = _vec(shape, "min", where), _vec(shape, "max", where)
        if np.any(hi <= lo):
            raise ConfigError(f"{where}.max", shape["max"], "greater than min on every axis")
        out.update(min=lo, max=hi)
        bb = (lo, hi)
    elif kind == "sphere":
        c, r = _vec(shape, "center", where), _num(shape, "radius", where)
        out.update(center=c, radius=r)
        bb = (c - r, c + r)
    elif kind == "cylinder":
        c, r = _vec(shape, "center", where), _num(shape, "radius", where)
        h = _num(shape, "height", where)
        axis = shape.get("axis", "y")
        if axis not in AXES:
            raise ConfigError(f"{where}.axis", axis, "one of x, y, z")
        a = AXES[axis]
        lo, hi = c - r, c + r
        lo[a], hi[a] = c[a], c[a] + h
        out.update(center=c, radius=r, height=h, axis=a)
        bb = (lo, hi)
    elif kind == "heightfield":
        h = _heights(shape, where, loaders["array"])
        lo2 = _vec(shape, "min", where, n=2) if "min" in shape else np.zeros(2)
        hi2 = _vec(shape, "max", where, n=2) if "max" in shape else extent[[0, 2]].copy()
        base = _num(shape, "base", where, positive=False, default=0.0)
        out.update(heights=h, min=lo2, max=hi2, base=base)
        bb = (np.array([lo2[0], -np.inf, lo2[1]]), np.array([hi2[0], base + h.max(), hi2[1]]))
    elif kind == "wave":
        depth = _num(shape, "depth", where)
        amp = _num(shape, "amplitude", where, positive=False, default=0.0)
        axis = shape.get("axis", "x")
        if axis not in ("x", "z"):
            raise ConfigError(f"{where}.axis", axis, "x or z (the wave runs along it)")
        mode = int(_num(shape, "mode", where, default=1))
        out.update(depth=depth, amplitude=amp, axis=AXES[axis], mode=mode)
        bb = (np.array([-np.inf, -np.inf, -np.inf]), np.array([np.inf, depth + abs(amp), np.inf]))
    else:  # mesh
        if "file" not in shape:
            raise ConfigError(f"{where}.file", None, "a triangle mesh file (OBJ, STL, PLY, ...)")
        verts, faces = loaders["mesh"](shape["file"], f"{where}.file")
        verts = np.asarray(verts, np.float64)
        vmin, vmax = verts.min(axis=0), verts.max(axis=0)
        centre = _vec(shape, "center", where) if "center" in shape else 0.5 * (vmin + vmax)
        size = _num(shape, "size", where, default=float((vmax - vmin).max()))
        scale = size / float((vmax - vmin).max())
        verts = (verts - 0.5 * (vmin + vmax)) * scale + centre
        out.update(vertices=np.ascontiguousarray(verts), faces=np.asarray(faces, np.int64),
                   file=str(shape["file"]))
        bb = (verts.min(axis=0), verts.max(axis=0))
    if "velocity" in shape:
        out["velocity"] = _vec(shape, "velocity", where)
    lo, hi = bb
    if np.any(hi <= 0) or np.any(lo >= extent):
        raise ConfigError(where, _describe(shape), f"a shape that overlaps the domain "
                          f"[0, {extent.round(4).tolist()}] m")
    return out


def _describe(shape):
    return {k: v for k, v in shape.items() if k not in ("heights",)}


def _bilinear(h, lo2, hi2, x, z):
    nx, nz = h.shape
    gx = np.clip((x - lo2[0]) / (hi2[0] - lo2[0]) * (nx - 1), 0, nx - 1)
    gz = np.clip((z - lo2[1]) / (hi2[1] - lo2[1]) * (nz - 1), 0, nz - 1)
    i = np.minimum(gx.astype(np.int64), nx - 2)
    k = np.minimum(gz.astype(np.int64), nz - 2)
    fx, fz = gx - i, gz - k
    return ((h[i, k] * (1 - fx) + h[i + 1, k] * fx) * (1 - fz)
            + (h[i, k + 1] * (1 - fx) + h[i + 1, k + 1] * fx) * fz)


def inside(shape, pts, extent):
    """bool[n]: points (n, 3) inside one parsed (non-mesh) shape."""
    kind = shape["shape"]
    if kind == "box":
        return np.all((pts >= shape["min"]) & (pts <= shape["max"]), axis=1)
    if kind == "sphere":
        return np.sum((pts - shape["center"]) ** 2, axis=1) <= shape["radius"] ** 2
    if kind == "cylinder":
        a = shape["axis"]
        others = [b for b in range(3) if b != a]
        d = pts[:, others] - shape["center"][others]
        t = pts[:, a] - shape["center"][a]
        return (np.sum(d * d, axis=1) <= shape["radius"] ** 2) & (t >= 0) & (t <= shape["height"])
    if kind == "heightfield":
        lo2, hi2 = shape["min"], shape["max"]
        x, z = pts[:, 0], pts[:, 2]
        within = (x >= lo2[0]) & (x <= hi2[0]) & (z >= lo2[1]) & (z <= hi2[1])
        return within & (pts[:, 1] <= shape["base"] + _bilinear(shape["heights"], lo2, hi2, x, z))
    if kind == "wave":
        a = shape["axis"]
        s = pts[:, a] / extent[a]
        surf = shape["depth"] + shape["amplitude"] * np.cos(shape["mode"] * np.pi * s)
        return pts[:, 1] <= surf
    raise ValueError(f"no point test for shape {kind}")


@njit(parallel=True, cache=True)
def _voxelise_mesh(tri, nx, ny, nz, dx, out):
    """Cells whose centre lies inside a closed triangle mesh: rays along +x from each
    (y, z) cell-centre line, inside between alternate crossings."""
    nt = tri.shape[0]
    for j in prange(ny):
        y = (j + 0.5) * dx
        xs = np.empty(nt)
        for k in range(nz):
            z = (k + 0.5) * dx
            m = 0
            for t in range(nt):
                ay, az = tri[t, 0, 1] - y, tri[t, 0, 2] - z
                by, bz = tri[t, 1, 1] - y, tri[t, 1, 2] - z
                cy, cz = tri[t, 2, 1] - y, tri[t, 2, 2] - z
                # signed areas of the projected triangle seen from the ray (y, z)
                w0 = by * cz - bz * cy
                w1 = cy * az - cz * ay
                w2 = ay * bz - az * by
                if (w0 >= 0 and w1 >= 0 and w2 >= 0) or (w0 <= 0 and w1 <= 0 and w2 <= 0):
                    s = w0 + w1 + w2
                    if s == 0.0:
                        continue
                    xs[m] = (w0 * tri[t, 0, 0] + w1 * tri[t, 1, 0] + w2 * tri[t, 2, 0]) / s
                    m += 1
            if m < 2:
                continue
            xx = np.sort(xs[:m])
            for q in range(0, m - 1, 2):
                i0 = int(np.ceil(xx[q] / dx - 0.5))
                i1 = int(np.floor(xx[q + 1] / dx - 0.5))
                for i in range(max(i0, 0), min(i1, nx - 1) + 1):
                    out[i, j, k] = 1


def voxelise(shape, grid):
    """uint8 (nx, ny, nz): 1 where the cell centre is inside the shape."""
    nx, ny, nz = grid.shape
    if shape["shape"] == "mesh":
        out = np.zeros((nx, ny, nz), np.uint8)
        tri = np.ascontiguousarray(shape["vertices"][shape["faces"]])
        # nudge the rays off vertices shared by several triangles
        tri = tri + np.array([0.0, 1e-7, 2e-7]) * grid.dx
        _voxelise_mesh(tri, nx, ny, nz, grid.dx, out)
        return out
    cx, cy, cz = grid.cell_centres()
    X, Y, Z = np.meshgrid(cx, cy, cz, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    return inside(shape, pts, grid.extent).reshape(nx, ny, nz).astype(np.uint8)
