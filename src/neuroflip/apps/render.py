"""neuroflip-render: an mp4 of a run from its renders or its meshes, and optionally
photoreal stills of chosen frames through Blender (bpy).

    neuroflip-render outputs/simulate/dam_break/2026-12-15_18-00-00
    neuroflip-render RUN_DIR --source meshes --width 1280 --height 720 --fps 30
    neuroflip-render RUN_DIR --stills 40,120 --engine cycles      # needs '.[blender]'

A run without renders or meshes exits with status 2 and one line.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _main(argv=None):
    from neuroflip.viz.blender import BlenderMissing
    from neuroflip.viz.video import SOURCES, NothingToRender

    ap = argparse.ArgumentParser(prog="neuroflip-render", description=__doc__.split("\n")[0])
    ap.add_argument("run_dir", help="a neuroflip-simulate run directory")
    ap.add_argument("--source", choices=SOURCES, default="auto",
                    help="renders/*.png, meshes/*.ply|obj, or auto: renders, else meshes")
    ap.add_argument("--output", default=None, help="the mp4 (default RUN_DIR/video.mp4)")
    ap.add_argument("--fps", type=float, default=None,
                    help="frames per second (default: real time, the scene's fps / K)")
    ap.add_argument("--width", type=int, default=960, help="mesh frames' width (960)")
    ap.add_argument("--height", type=int, default=540, help="mesh frames' height (540)")
    ap.add_argument("--no-video", action="store_true", help="only the stills")
    ap.add_argument("--stills", default="", help="frames for Blender stills, e.g. 40,120")
    ap.add_argument("--engine", choices=("cycles", "eevee"), default="cycles")
    ap.add_argument("--samples", type=int, default=64, help="Cycles samples per pixel")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    run_dir = Path(a.run_dir)
    if not run_dir.is_dir():
        print(f"neuroflip-render: error: {run_dir} is not a directory", file=sys.stderr)
        return 2
    if a.width < 2 or a.height < 2:
        print(f"neuroflip-render: error: --width/--height {a.width}x{a.height}: 2 or more",
              file=sys.stderr)
        return 2
    try:
        stills = [int(f) for f in a.stills.split(",") if f.strip()]
    except ValueError:
        print(f"neuroflip-render: error: --stills={a.stills!r}: frame numbers, e.g. 40,120",
              file=sys.stderr)
        return 2
    try:
        if not a.no_video:
            _video(run_dir, a)
        if stills:
            _stills(run_dir, stills, a)
    except (NothingToRender, FileNotFoundError, BlenderMissing) as e:
        print(f"neuroflip-render: error: {e}", file=sys.stderr)
        return 2
    return 0


def _video(run_dir, a):
    from tqdm import tqdm

    from neuroflip.viz.video import (
        default_fps,
        frame_files,
        mesh_frames,
        png_frames,
        run_info,
        write_mp4,
    )

    kind, files = frame_files(run_dir, a.source)
    info = run_info(run_dir)
    fps = a.fps or default_fps(info, kind)
    out = Path(a.output) if a.output else run_dir / "video.mp4"
    images = png_frames(files) if kind == "renders" else \
        mesh_frames(files, run_dir, info, a.width, a.height)
    with tqdm(total=len(files), unit="frame", desc=f"{kind} -> {out.name}",
              disable=a.no_progress, file=sys.stderr) as bar:
        n = write_mp4(images, out, fps, bar)
    print(f"{out}: {n} frames from {kind}, {fps:g} fps")


def _stills(run_dir, frames, a):
    from neuroflip.viz.blender import render_stills
    from neuroflip.viz.video import run_extent, run_info, scene_camera

    info = run_info(run_dir)
    extent = run_extent(info)
    if extent is None:
        raise FileNotFoundError(f"{run_dir}/summary.json (the domain's size) is missing")
    paths = render_stills(run_dir, frames, run_dir / "stills", extent, a.engine, a.samples,
                          2 * a.width, 2 * a.height, scene_camera(info))
    for p in paths:
        print(p)


def main(argv=None):
    sys.exit(_main(argv))


if __name__ == "__main__":
    main()
