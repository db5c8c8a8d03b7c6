# A dam break hits a mesh obstacle (scripts/make_mesh.py) and two cylinders (Fig. 1 right).
name: dam_mesh
size: [2.0, 1.0, 1.0]
resolution: 64
fps: 60
frames: 200
liquid:
  - {shape: box, min: [0.0, 0.0, 0.0], max: [0.5, 0.7, 1.0]}
obstacles:
  - {shape: mesh, file: boulder.obj, center: [1.15, 0.14, 0.5], size: 0.45}
  - {shape: cylinder, center: [1.6, 0.0, 0.25], radius: 0.07, height: 0.5, axis: y}
  - {shape: cylinder, center: [1.6, 0.0, 0.75], radius: 0.07, height: 0.5, axis: y}
open_sides: []
motion: null
camera: null         # the renders' camera: {azimuth: 35, elevation: 28, distance: 1.25} (degrees; domain diagonals)
