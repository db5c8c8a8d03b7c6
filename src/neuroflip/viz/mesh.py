"""Surface meshes of the liquid and the obstacles, for the tools users render with.

Marching cubes (scikit-image) of a cell-centred level set at its zero crossing, in
metres from the domain's min corner (the frame record's particle coordinates). The
domain's sides are closed: the level set is continued one layer beyond every side by
its mirror image |phi|, so a liquid cell against a side crosses zero exactly on the
side's face and the mesh is watertight, capped where the liquid meets the walls, and
encloses the level set's volume fraction but for the box's edges, which marching cubes
chamfers by half a sample each way (a 12-cell tank filled 4.3 cells deep: 2.7% short
at the grid's sampling, 0.4% at ``upsample=2``; the R = 20 hydrostatic tank: 0.24%).
``smoothing`` (a Gaussian of that many cells over phi) and ``upsample``
(a finer sampling of the trilinear level set) are for output only; the simulation
never sees them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from neuroflip.io.runs import write_bytes_atomic

MESH_FORMATS = ("ply", "obj")


def smooth_level_set(phi_hat, sigma):
    """phi_hat blurred by a Gaussian of ``sigma`` cells (``sigma`` 0: phi_hat itself).

    The blur of a signed distance keeps flat surfaces where they are and rounds off
    features below sigma (the particles' bumps); the far field beyond the band is flat,
    so the blur does not move the surface there."""
    if not sigma:
        return phi_hat
    from scipy.ndimage import gaussian_filter

    return gaussian_filter(np.asarray(phi_hat, np.float64), float(sigma), mode="nearest")


def _closed(phi):
    """phi with one layer beyond each side: the mirror |phi| (a zero crossing on the
    side's face where a side cell is liquid, none where it is air)."""
    out = np.pad(np.asarray(phi, np.float64), 1, mode="edge")
    for axis in range(3):
        for end in (0, -1):
            sl = [slice(None)] * 3
            sl[axis] = end
            face = out[tuple(sl)]
            np.abs(face, out=face)
            face[face == 0] = 1e-6  # a cell centre exactly on the surface: no double wall
    return out


def level_set_mesh(phi_hat, dx, smoothing=0.0, upsample=1):
    """A ``trimesh.Trimesh`` of {phi_hat = 0}: phi_hat cell-centred, in cells; vertices in
    metres from the domain's min corner; None where the level set has no liquid."""
    import trimesh
    from skimage.measure import marching_cubes

    phi = smooth_level_set(phi_hat, smoothing)
    if not np.any(phi < 0):
        return None
    step = 1.0
    if upsample > 1:
        from scipy.ndimage import map_coordinates

        k = int(upsample)
        axes = [np.arange(k * n) / k - (k - 1) / (2 * k) for n in phi.shape]
        grid = np.meshgrid(*axes, indexing="ij")
        phi = map_coordinates(phi, grid, order=1, mode="nearest")
        step = 1.0 / k
    closed = _closed(phi)
    verts, faces, _, _ = marching_cubes(closed, 0.0, spacing=(step * dx,) * 3,
                                        allow_degenerate=False)
    # sample i of the padded array lies at (i - 1 + 1/2) * step cells from the min corner
    verts -= 0.5 * step * dx
    # scikit-image winds the faces so that their normals point to increasing values (the
    # air): outward, a positive volume
    return trimesh.Trimesh(verts, faces, process=True)


def write_mesh(mesh, path, fmt=None):
    """``mesh`` to ``path`` through a temporary name and a rename (no half-written file
    for a reader to find); ``fmt`` ply or obj (default: the suffix)."""
    path = Path(path)
    fmt = fmt or path.suffix.lstrip(".")
    if fmt not in MESH_FORMATS:
        raise ValueError(f"mesh format {fmt!r}: one of {MESH_FORMATS}")
    data = mesh.export(file_type=fmt)
    return write_bytes_atomic(path, data if isinstance(data, bytes) else data.encode())


def obstacle_mesh(sim, upsample=1):
    """The obstacles of a Simulation from their signed distance (never smoothed); None
    without obstacles."""
    if sim.solid_sdf is None:
        return None
    return level_set_mesh(sim.solid_sdf / sim.dx, sim.dx, 0.0, upsample)


def simulation_meshes(sim, smoothing=0.0, upsample=1):
    """(liquid, obstacles) meshes of a Simulation's current state (either may be None)."""
    return level_set_mesh(sim.phi, sim.dx, smoothing, upsample), obstacle_mesh(sim, upsample)
