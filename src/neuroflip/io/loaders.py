"""Loading the files a scene names: triangle meshes (via trimesh) and .npy arrays.

Relative paths are tried against the working directory first, then against the
package's own assets (``neuroflip/assets``), so shipped scenes work anywhere.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from neuroflip.sim.errors import ConfigError

ASSETS = Path(__file__).resolve().parent.parent / "assets"


def resolve(path, key) -> Path:
    p = Path(str(path)).expanduser()
    for cand in ([p] if p.is_absolute() else [Path.cwd() / p, ASSETS / p]):
        if cand.is_file():
            return cand
    raise ConfigError(key, str(path), f"an existing file (looked in {Path.cwd()} and {ASSETS})")


def load_mesh(path, key="mesh.file"):
    """(vertices (n, 3) float64, faces (m, 3) int64) of a closed triangle mesh."""
    import trimesh

    f = resolve(path, key)
    try:
        mesh = trimesh.load(f, force="mesh", process=True)
    except Exception as e:  # trimesh raises many types for unreadable files
        raise ConfigError(key, str(path), f"a readable triangle mesh ({type(e).__name__}: {e})") \
            from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ConfigError(key, str(path), "a file holding at least one triangle")
    if not mesh.is_watertight:
        raise ConfigError(key, str(path), "a closed (watertight) mesh, so that inside is defined")
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)


def load_array(path, key="heightfield.file"):
    f = resolve(path, key)
    try:
        return np.load(f, allow_pickle=False)
    except Exception as e:
        raise ConfigError(key, str(path), f"a readable .npy array ({type(e).__name__})") from None
