"""Make the obstacle mesh that the dam_mesh scene uses (src/neuroflip/assets/boulder.obj).

A closed, star-shaped "boulder": an icosphere whose radius is perturbed by a few
smooth lobes, flattened at the base so it sits on the floor. Deterministic.
    python scripts/make_mesh.py
"""

from pathlib import Path

import numpy as np
import trimesh


def boulder(subdivisions=3):
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    v = m.vertices.copy()
    x, y, z = v.T
    r = (1.0 + 0.18 * np.sin(3 * x + 1.0) * np.cos(2 * z) + 0.12 * np.cos(4 * y + 0.5 * x)
         + 0.10 * np.sin(5 * z + 2 * y))
    v = v * r[:, None] * np.array([1.3, 0.8, 1.0])  # longer than tall
    v[:, 1] = np.maximum(v[:, 1], -0.55)  # flat base
    out = trimesh.Trimesh(v, m.faces, process=True)
    assert out.is_watertight
    return out


if __name__ == "__main__":
    path = Path(__file__).resolve().parent.parent / "src" / "neuroflip" / "assets" / "boulder.obj"
    mesh = boulder()
    mesh.export(path)
    print(f"wrote {path}: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces, "
          f"watertight={mesh.is_watertight}")
