"""Videos of a run: an mp4 from its renders (``renders/frame_NNNNNN.png``) or from its
surface meshes (``meshes/frame_NNNNNN.ply|obj``, drawn by ``render_meshes``), written by
imageio's ffmpeg (the imageio-ffmpeg wheel carries the binary)."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np

FRAME_FILE = re.compile(r"frame_(\d{6})\.(png|ply|obj)$")
SOURCES = ("auto", "renders", "meshes")


class NothingToRender(ValueError):
    """A run directory without renders or meshes (the app exits 2 with this line)."""


def frame_files(run_dir, source="auto"):
    """(source, [(frame, path), ...] in frame order) of a run: its renders, else (auto)
    its meshes."""
    run_dir = Path(run_dir)
    if source not in SOURCES:
        raise ValueError(f"source {source!r}: one of {SOURCES}")
    for kind, folder in (("renders", "renders"), ("meshes", "meshes")):
        if source not in ("auto", kind):
            continue
        found = []
        for p in sorted((run_dir / folder).glob("frame_*")):
            m = FRAME_FILE.search(p.name)
            if m and (kind == "renders") == (m.group(2) == "png"):
                found.append((int(m.group(1)), p))
        if found:
            return kind, found
    want = "renders or meshes" if source == "auto" else source
    raise NothingToRender(f"{run_dir} has no {want} (run neuroflip-simulate with "
                          f"output.render_every=K or output.meshes_every=K)")


def run_info(run_dir):
    """The run's summary.json (its config and grid), {} where there is none."""
    try:
        return json.loads((Path(run_dir) / "summary.json").read_text())
    except (OSError, ValueError):
        return {}


def run_extent(info):
    """The run's domain size in metres (grid x dx from its summary), None without one."""
    if not info.get("grid"):
        return None
    return np.asarray(info["grid"], np.float64) * float(info["dx"])


def scene_camera(info):
    """The run's ``scene.camera`` (azimuth, elevation, distance), {} for the default."""
    return dict(((info.get("config") or {}).get("scene") or {}).get("camera") or {})


def default_fps(info, kind):
    """Real time: the scene's frames per second over the output's every-K (30 without a
    summary)."""
    cfg = info.get("config") or {}
    fps = (cfg.get("scene") or {}).get("fps")
    every = (cfg.get("output") or {}).get("render_every" if kind == "renders" else
                                          "meshes_every")
    if not fps or not every:
        return 30.0
    return float(fps) / float(every)


def mesh_frames(files, run_dir, info, width, height):
    """Images of each mesh frame (with the run's obstacles), from the renders' camera."""
    import trimesh

    from neuroflip.viz.render import render_meshes

    extent = run_extent(info)
    obstacles = None
    for p in sorted((Path(run_dir) / "meshes").glob("obstacles.*")):
        obstacles = trimesh.load(p, force="mesh")
        break
    cam = scene_camera(info)
    for _, path in files:
        liquid = trimesh.load(path, force="mesh")
        ext = extent if extent is not None else liquid.bounds[1]
        yield render_meshes([(liquid, "liquid"), (obstacles, "obstacle")], ext, width, height,
                            **cam)


def png_frames(files):
    import imageio.v3 as iio

    for _, path in files:
        img = iio.imread(path)
        yield img[..., :3]


def write_mp4(images, path, fps, progress=None):
    """Frames (uint8 or float in [0, 1], H x W x 3) to an H.264 mp4 through a temporary
    name and a rename; odd sizes lose their last row/column (yuv420p needs even ones).
    Returns the number of frames written."""
    import imageio.v2 as imageio

    path = Path(path)
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    n = 0
    writer = imageio.get_writer(tmp, fps=float(fps), codec="libx264", quality=8,
                                macro_block_size=1, pixelformat="yuv420p",
                                ffmpeg_log_level="error")
    try:
        for img in images:
            a = np.asarray(img)
            if a.dtype != np.uint8:
                a = (np.clip(a, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
            h, w = a.shape[0] & ~1, a.shape[1] & ~1
            writer.append_data(np.ascontiguousarray(a[:h, :w, :3]))
            n += 1
            if progress is not None:
                progress.update()
    finally:
        writer.close()
    if n == 0:
        tmp.unlink(missing_ok=True)
        raise NothingToRender(f"no frames to write to {path}")
    os.replace(tmp, path)
    return n
