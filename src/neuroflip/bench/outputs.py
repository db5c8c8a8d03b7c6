"""What each output costs (``neuroflip-bench task=outputs``): one scene run with PCG from
the same initial state with no outputs, with renders, with meshes and with both, every
``outputs.every`` frames; per setting the median step time (the simulation's own clock,
outputs excluded) and per output its milliseconds per write, then the cost of encoding
the renders and the meshes into mp4s. Targets: the step's time with meshes on (and with
renders on) over the time with outputs off, within timing noise: outputs are written
between frames, off the hot path."""

from __future__ import annotations

import statistics
import time
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from neuroflip.bench.report import target
from neuroflip.pipeline.config import CONF_DIR, with_scene

SETTINGS = {  # name: output.* keys (every K frames where 1)
    "off": {"render_every": 0, "meshes_every": 0},
    "renders": {"render_every": 1, "meshes_every": 0},
    "meshes": {"render_every": 0, "meshes_every": 1},
    "both": {"render_every": 1, "meshes_every": 1},
}


def _cfg(cfg, oc, keys):
    c = with_scene(cfg, str(oc.scene), "outputs.scene")
    OmegaConf.set_struct(c, False)
    c.output = OmegaConf.load(Path(CONF_DIR) / "simulate.yaml").output
    for k, v in {"frames_every": 0, **OmegaConf.to_container(oc.output, resolve=True),
                 **{k: (int(oc.every) if v else 0) for k, v in keys.items()}}.items():
        OmegaConf.update(c, f"output.{k}", v)
    OmegaConf.update(c, "resolution", int(oc.resolution))
    OmegaConf.update(c, "frames", int(oc.frames))
    OmegaConf.update(c, "progress", False)
    return c


def bench_outputs(cfg: DictConfig, run_dir: Path) -> dict:
    from neuroflip.pipeline.simulate import run
    from neuroflip.viz.video import frame_files, mesh_frames, png_frames, run_info, write_mp4

    oc = cfg.outputs
    # one short run of everything first: compilation stays out of the figures
    warm = _cfg(cfg, oc, SETTINGS["both"])
    OmegaConf.update(warm, "frames", 2)
    (run_dir / "warmup").mkdir(parents=True, exist_ok=True)
    run(warm, run_dir / "warmup")
    step, writes, last = {k: [] for k in SETTINGS}, {}, {}
    for rep in range(int(oc.repeats)):  # the settings in turn, so drift hits all alike
        for name, keys in SETTINGS.items():
            d = run_dir / f"{name}_{rep}"
            d.mkdir(parents=True, exist_ok=True)
            s = run(_cfg(cfg, oc, keys), d)
            step[name].append(s["medians"]["step_ms"])
            for k, v in s["output_ms_per_write"].items():
                writes.setdefault(k, []).append(v)
            last[name] = d
    step_ms = {k: statistics.median(v) for k, v in step.items()}
    write_ms = {k: statistics.median(v) for k, v in writes.items()}
    video = {}
    for kind in ("renders", "meshes"):
        d = last["both"]
        _, files = frame_files(d, kind)
        info = run_info(d)
        images = png_frames(files) if kind == "renders" else \
            mesh_frames(files, d, info, int(oc.output.render_width),
                        int(oc.output.render_height))
        t = time.perf_counter()
        n = write_mp4(images, d / f"{kind}.mp4", 30)
        video[kind] = (time.perf_counter() - t) * 1e3 / n
    mesh_dir = last["meshes"] / "meshes"
    sizes = [p.stat().st_size for p in mesh_dir.glob("frame_*")]
    print(f"{oc.scene} R={oc.resolution}, {oc.frames} frames, outputs every {oc.every}, "
          f"{oc.output.render_width}x{oc.output.render_height}, median of {oc.repeats}:")
    for name in SETTINGS:
        print(f"  step with outputs {name:8s} {step_ms[name]:8.2f} ms/frame")
    for k, v in write_ms.items():
        print(f"  {k:10s} {v:8.2f} ms per write (outside the step)")
    for k, v in video.items():
        print(f"  mp4 from {k:8s} {v:8.2f} ms per video frame (decode/draw + encode)")
    if sizes:
        print(f"  mesh files: {statistics.fmean(sizes) / 1024:.0f} KiB per frame "
              f"({oc.output.mesh_format})")
    targets = [target("step_ms_meshes_on_over_off", step_ms["meshes"] / step_ms["off"],
                      "<=", float(oc.noise)),
               target("step_ms_renders_on_over_off", step_ms["renders"] / step_ms["off"],
                      "<=", float(oc.noise))]
    return {"step_ms": step_ms, "step_ms_runs": step, "write_ms": write_ms,
            "video_ms_per_frame": video, "mesh_kib_per_frame":
            statistics.fmean(sizes) / 1024 if sizes else None, "targets": targets}
