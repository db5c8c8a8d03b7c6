"""Surface renders of the liquid (and obstacles) by ray marching the level sets.

A small numba ray caster: perspective camera, sphere tracing on phi (in cells),
bisection at the first crossing, Lambert plus a specular highlight, a checker
floor. Fast enough to render every few frames of a run (README: its cost per frame).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from neuroflip.sim.interp import gradient, sample

WATER = np.array([0.22, 0.47, 0.85])
SOLIDC = np.array([0.78, 0.72, 0.62])


@njit(cache=True)
def _field(phi, sdf, has_solid, x, y, z, inv_dx):
    a = sample(phi, x, y, z, inv_dx, 0.5, 0.5, 0.5)
    b = sample(sdf, x, y, z, inv_dx, 0.5, 0.5, 0.5) if has_solid else 1e9
    return a, b


@njit(cache=True)
def _ray(px, py, w, h, tanf, aspect, fwd, right, up):
    """The unit view direction through pixel (px, py)."""
    sx = (2.0 * (px + 0.5) / w - 1.0) * tanf * aspect
    sy = (1.0 - 2.0 * (py + 0.5) / h) * tanf
    d0 = fwd[0] + sx * right[0] + sy * up[0]
    d1 = fwd[1] + sx * right[1] + sy * up[1]
    d2 = fwd[2] + sx * right[2] + sy * up[2]
    dn = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    return d0 / dn, d1 / dn, d2 / dn, sy


@njit(cache=True)
def _shade(nx, ny, nz, d, colour, highlight):
    """Lambert under the one light (plus a specular highlight for the water) of a surface
    with normal n seen along d; RGB in [0, 1]."""
    ln = np.sqrt(0.45 ** 2 + 0.8 ** 2 + 0.35 ** 2)
    lx, ly, lz = 0.45 / ln, 0.8 / ln, 0.35 / ln
    nn = np.sqrt(nx * nx + ny * ny + nz * nz) + 1e-12
    nx, ny, nz = nx / nn, ny / nn, nz / nn
    lam = 0.35 + 0.65 * max(0.0, nx * lx + ny * ly + nz * lz)
    spec = 0.0
    if highlight:
        hx, hy, hz = lx - d[0], ly - d[1], lz - d[2]
        hn = np.sqrt(hx * hx + hy * hy + hz * hz) + 1e-12
        spec = 0.5 * max(0.0, (nx * hx + ny * hy + nz * hz) / hn) ** 40
    return (min(1.0, colour[0] * lam + spec), min(1.0, colour[1] * lam + spec),
            min(1.0, colour[2] * lam + spec))


@njit(parallel=True, cache=True)
def _raycast(phi, sdf, has_solid, dx, extent, eye, fwd, right, up, fov, water, solidc, img):
    h, w, _ = img.shape
    inv_dx = 1.0 / dx
    tanf = np.tan(0.5 * fov)
    aspect = w / h
    for py in prange(h):
        for px in range(w):
            d0, d1, d2, sy = _ray(px, py, w, h, tanf, aspect, fwd, right, up)
            d = (d0, d1, d2)
            # background: soft vertical gradient
            shade = 0.85 + 0.15 * sy
            c0, c1, c2 = 0.93 * shade, 0.95 * shade, 0.98 * shade
            # slab intersection with the domain box
            t0, t1 = 0.0, 1e30
            for a in range(3):
                if abs(d[a]) < 1e-12:
                    if eye[a] < 0 or eye[a] > extent[a]:
                        t1 = -1.0
                    continue
                ta = (0.0 - eye[a]) / d[a]
                tb = (extent[a] - eye[a]) / d[a]
                if ta > tb:
                    ta, tb = tb, ta
                t0 = max(t0, ta)
                t1 = min(t1, tb)
            if t1 > t0:
                t = t0 + 1e-6
                hit = 0
                prev_t = t
                while t < t1:
                    x, y, z = eye[0] + t * d[0], eye[1] + t * d[1], eye[2] + t * d[2]
                    a, b = _field(phi, sdf, has_solid, x, y, z, inv_dx)
                    if a < 0.0:
                        hit = 1
                        break
                    if b < 0.0:
                        hit = 2
                        break
                    prev_t = t
                    t += max(0.3, 0.8 * min(a, b)) * dx
                if hit > 0:
                    lo_t, hi_t = prev_t, t
                    for _ in range(8):
                        mid = 0.5 * (lo_t + hi_t)
                        x, y, z = eye[0] + mid * d[0], eye[1] + mid * d[1], eye[2] + mid * d[2]
                        a, b = _field(phi, sdf, has_solid, x, y, z, inv_dx)
                        v = a if hit == 1 else b
                        if v < 0.0:
                            hi_t = mid
                        else:
                            lo_t = mid
                    t = hi_t
                    x, y, z = eye[0] + t * d[0], eye[1] + t * d[1], eye[2] + t * d[2]
                    e = 0.5 * dx
                    f = phi if hit == 1 else sdf
                    nx, ny, nz = gradient(f, x, y, z, inv_dx, e)
                    c0, c1, c2 = _shade(nx, ny, nz, d, water if hit == 1 else solidc,
                                        hit == 1)
                elif d[1] < 0.0:
                    # the floor (y = 0) inside the domain: a checker of 8 tiles a side
                    tf = -eye[1] / d[1]
                    fx, fz = eye[0] + tf * d[0], eye[2] + tf * d[2]
                    if 0.0 <= fx <= extent[0] and 0.0 <= fz <= extent[2]:
                        tile = max(extent[0], extent[2]) / 8.0
                        chk = (int(fx / tile) + int(fz / tile)) % 2
                        g = 0.82 if chk else 0.68
                        c0, c1, c2 = g, g, g * 0.97
            img[py, px, 0] = c0
            img[py, px, 1] = c1
            img[py, px, 2] = c2


def camera(extent, azimuth=35.0, elevation=28.0, distance=1.25):
    """(eye, forward, right, up) of the camera orbiting the domain's centre (metres)."""
    extent = np.asarray(extent, np.float64)
    centre = 0.5 * extent
    centre[1] *= 0.7
    r = distance * float(np.linalg.norm(extent))
    az, el = np.radians(azimuth), np.radians(elevation)
    eye = centre + r * np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])
    fwd = centre - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    return eye, fwd, right, up


def render_surface(phi_hat, solid_phi_hat, dx, extent, width=960, height=540,
                   azimuth=35.0, elevation=28.0, distance=1.25, fov_deg=40.0, smoothing=0.0):
    """An RGB float image (height, width, 3) of the liquid surface and obstacles.

    ``phi_hat`` and ``solid_phi_hat`` are cell-centred signed distances in cells
    (the latter may be None). The camera orbits the domain centre. ``smoothing``: a
    Gaussian of that many cells over the liquid's level set first (output only; the
    meshes' ``output.mesh_smoothing`` is the same blur).
    """
    from neuroflip.viz.mesh import smooth_level_set

    phi_hat = smooth_level_set(phi_hat, smoothing)
    eye, fwd, right, up = camera(extent, azimuth, elevation, distance)
    img = np.zeros((height, width, 3))
    has_solid = solid_phi_hat is not None
    sdf = solid_phi_hat if has_solid else np.zeros((2, 2, 2))
    _raycast(np.ascontiguousarray(phi_hat, dtype=np.float64),
             np.ascontiguousarray(sdf, dtype=np.float64), has_solid, float(dx),
             np.asarray(extent, np.float64), eye, fwd, right, up, np.radians(fov_deg), WATER,
             SOLIDC, img)
    return img


def render_simulation(sim, width=960, height=540, smoothing=0.0):
    """The current state of a Simulation: its liquid level set and its obstacles, from
    its scene's camera (``scene.camera``)."""
    solid = sim.solid_sdf / sim.dx if sim.solid_sdf is not None else None
    return render_surface(sim.phi, solid, sim.dx, sim.extent, width, height,
                          smoothing=smoothing, **(sim.spec.camera or {}))


def save_png(img, path, title=None):
    """Write an image with matplotlib (no GUI backend needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if title is None:
        plt.imsave(path, np.clip(img, 0, 1))
        return
    h, w, _ = img.shape
    fig = plt.figure(figsize=(w / 100, h / 100), dpi=100)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.imshow(np.clip(img, 0, 1))
    ax.axis("off")
    size = max(9.0, h / 36)  # points: about 1/30 of the height
    ax.text(0.012 * w, 0.012 * w + size * 1.4, title, fontsize=size, color="0.15")
    fig.savefig(path, dpi=100)
    plt.close(fig)


@njit(cache=True)
def _rasterize(verts, normals, faces, colour, eye, fwd, right, up, fov, img, zbuf):
    """Z-buffered triangles over ``img`` with the ray caster's camera and shading:
    vertex normals interpolated per pixel, Lambert plus (for ``colour``'s water) the
    same highlight."""
    h, w, _ = img.shape
    tanf = np.tan(0.5 * fov)
    aspect = w / h
    nv = verts.shape[0]
    sx = np.empty(nv)
    sy = np.empty(nv)
    sz = np.empty(nv)
    for i in range(nv):
        q0, q1, q2 = verts[i, 0] - eye[0], verts[i, 1] - eye[1], verts[i, 2] - eye[2]
        zf = q0 * fwd[0] + q1 * fwd[1] + q2 * fwd[2]
        xr = q0 * right[0] + q1 * right[1] + q2 * right[2]
        yu = q0 * up[0] + q1 * up[1] + q2 * up[2]
        sz[i] = zf
        if zf > 1e-9:
            sx[i] = (xr / (zf * tanf * aspect) + 1.0) * 0.5 * w - 0.5
            sy[i] = (1.0 - yu / (zf * tanf)) * 0.5 * h - 0.5
    water = colour[2] > colour[0]
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        if sz[a] <= 1e-9 or sz[b] <= 1e-9 or sz[c] <= 1e-9:
            continue
        area = (sx[b] - sx[a]) * (sy[c] - sy[a]) - (sx[c] - sx[a]) * (sy[b] - sy[a])
        if abs(area) < 1e-12:
            continue
        x0 = max(int(np.floor(min(sx[a], sx[b], sx[c]))), 0)
        x1 = min(int(np.ceil(max(sx[a], sx[b], sx[c]))), w - 1)
        y0 = max(int(np.floor(min(sy[a], sy[b], sy[c]))), 0)
        y1 = min(int(np.ceil(max(sy[a], sy[b], sy[c]))), h - 1)
        for py in range(y0, y1 + 1):
            for px in range(x0, x1 + 1):
                wa = ((sx[b] - px) * (sy[c] - py) - (sx[c] - px) * (sy[b] - py)) / area
                wb = ((sx[c] - px) * (sy[a] - py) - (sx[a] - px) * (sy[c] - py)) / area
                wc = 1.0 - wa - wb
                if wa < 0 or wb < 0 or wc < 0:
                    continue
                z = wa * sz[a] + wb * sz[b] + wc * sz[c]
                if z >= zbuf[py, px]:
                    continue
                zbuf[py, px] = z
                nx = wa * normals[a, 0] + wb * normals[b, 0] + wc * normals[c, 0]
                ny = wa * normals[a, 1] + wb * normals[b, 1] + wc * normals[c, 1]
                nz = wa * normals[a, 2] + wb * normals[b, 2] + wc * normals[c, 2]
                d0, d1, d2, _ = _ray(px, py, w, h, tanf, aspect, fwd, right, up)
                img[py, px, 0], img[py, px, 1], img[py, px, 2] = _shade(
                    nx, ny, nz, (d0, d1, d2), colour, water)


def render_meshes(meshes, extent, width=960, height=540, azimuth=35.0, elevation=28.0,
                  distance=1.25, fov_deg=40.0):
    """An RGB float image of triangle meshes (``trimesh.Trimesh`` in metres from the
    domain's min corner): ``meshes`` a list of (mesh, "liquid" | "obstacle"), over the ray
    caster's background and floor, from the same camera as ``render_surface``."""
    eye, fwd, right, up = camera(extent, azimuth, elevation, distance)
    fov = np.radians(fov_deg)
    img = np.zeros((height, width, 3))
    empty = np.ones((2, 2, 2))  # no liquid, no solid: background and floor only
    ext = np.asarray(extent, np.float64)
    _raycast(empty, empty, False, float(max(ext)), ext, eye, fwd, right, up, fov, WATER,
             SOLIDC, img)
    zbuf = np.full((height, width), np.inf)
    for mesh, kind in meshes:
        if mesh is None or len(mesh.faces) == 0:
            continue
        _rasterize(np.ascontiguousarray(mesh.vertices, np.float64),
                   np.ascontiguousarray(mesh.vertex_normals, np.float64),
                   np.ascontiguousarray(mesh.faces, np.int64),
                   WATER if kind == "liquid" else SOLIDC, eye, fwd, right, up, fov, img, zbuf)
    return img
