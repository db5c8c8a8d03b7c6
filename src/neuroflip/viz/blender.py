"""Photoreal stills of a run's meshes through Blender as a Python module (``bpy``, the
optional extra ``pip install '.[blender]'``), headless, in the paper's figure style:
glass-like water, matte obstacles, a ground plane, one sun, and the camera of the
built-in renders (neuroflip's y-up metres become Blender's z-up).

Nothing here is imported unless stills are asked for; without ``bpy`` the app says so in
one line (exit status 2)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


class BlenderMissing(RuntimeError):
    pass


def have_bpy() -> bool:
    try:
        import bpy  # noqa: F401
    except ImportError:
        return False
    return True


def _bpy():
    try:
        import bpy
    except ImportError:
        raise BlenderMissing("Blender stills need bpy: pip install '.[blender]' "
                             "(Blender as a Python module)") from None
    return bpy


def to_blender(p):
    """neuroflip (x, y up, z) -> Blender (x, -z, y up)."""
    p = np.asarray(p, np.float64)
    return np.array([p[0], -p[2], p[1]])


def _material(bpy, name, colour, water):
    m = bpy.data.materials.new(name)
    m.use_nodes = True
    bsdf = m.node_tree.nodes.get("Principled BSDF")
    linear = [float(c) ** 2.2 for c in colour]  # the renders' sRGB colours, in Blender's linear
    bsdf.inputs["Base Color"].default_value = (*linear, 1.0)
    bsdf.inputs["Roughness"].default_value = 0.05 if water else 0.6
    if water:
        for key in ("Transmission Weight", "Transmission"):  # Blender 4+ / 3.x
            if key in bsdf.inputs:
                bsdf.inputs[key].default_value = 0.6
                break
        bsdf.inputs["IOR"].default_value = 1.33
    return m


def _import_mesh(bpy, path, material):
    before = set(bpy.data.objects)
    suffix = Path(path).suffix.lower()
    if suffix == ".ply":
        bpy.ops.wm.ply_import(filepath=str(path))
    else:
        bpy.ops.wm.obj_import(filepath=str(path))
    for ob in set(bpy.data.objects) - before:
        ob.rotation_euler = (np.pi / 2, 0.0, 0.0)  # y-up file to Blender's z-up
        ob.data.materials.clear()
        ob.data.materials.append(material)
        for poly in ob.data.polygons:
            poly.use_smooth = True


def render_stills(run_dir, frames, out_dir, extent, engine="CYCLES", samples=64,
                  width=1920, height=1080, cam=None):
    """``out_dir/still_NNNNNN.png`` of each chosen frame's mesh (and the obstacles), from
    the renders' camera (``cam``: the scene's azimuth, elevation, distance); returns the
    paths written."""
    from neuroflip.viz.render import SOLIDC, WATER, camera

    bpy = _bpy()
    run_dir, out_dir = Path(run_dir), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    meshes = run_dir / "meshes"
    written = []
    for frame in frames:
        liquid = next(iter(sorted(meshes.glob(f"frame_{frame:06d}.*"))), None)
        if liquid is None:
            raise FileNotFoundError(f"{meshes} has no mesh of frame {frame}")
        bpy.ops.wm.read_factory_settings(use_empty=True)
        scene = bpy.context.scene
        scene.render.engine = "CYCLES" if engine.upper() == "CYCLES" else \
            "BLENDER_EEVEE_NEXT" if hasattr(bpy.types, "EEVEE_NEXT") else "BLENDER_EEVEE"
        if scene.render.engine == "CYCLES":
            scene.cycles.samples = int(samples)
            scene.cycles.device = "CPU"
        scene.render.resolution_x, scene.render.resolution_y = int(width), int(height)
        _import_mesh(bpy, liquid, _material(bpy, "water", WATER, True))
        for obs in sorted(meshes.glob("obstacles.*")):
            _import_mesh(bpy, obs, _material(bpy, "obstacle", SOLIDC, False))
            break
        ext = np.asarray(extent, np.float64)
        bpy.ops.mesh.primitive_plane_add(size=4.0 * float(ext.max()),
                                         location=tuple(to_blender([ext[0] / 2, 0, ext[2] / 2])))
        bpy.context.object.data.materials.append(_material(bpy, "ground", (0.8, 0.8, 0.78),
                                                           False))
        bpy.ops.object.light_add(type="SUN", rotation=(0.6, 0.2, 0.8))
        bpy.context.object.data.energy = 3.0
        eye, fwd, _, _ = camera(ext, **(cam or {}))
        cam_data = bpy.data.cameras.new("camera")
        cam_data.sensor_fit = "VERTICAL"  # the renders' vertical field of view
        cam_data.angle_y = float(np.radians(40.0))
        cam = bpy.data.objects.new("camera", cam_data)
        scene.collection.objects.link(cam)
        cam.location = tuple(to_blender(eye))
        target = to_blender(eye + fwd)
        from mathutils import Vector

        direction = Vector(tuple(target)) - Vector(tuple(to_blender(eye)))
        cam.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
        scene.camera = cam
        world = bpy.data.worlds.new("world")
        world.use_nodes = True
        world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.9, 0.92, 0.96, 1)
        scene.world = world
        path = out_dir / f"still_{frame:06d}.png"
        scene.render.filepath = str(path)
        bpy.ops.render.render(write_still=True)
        written.append(path)
    return written
