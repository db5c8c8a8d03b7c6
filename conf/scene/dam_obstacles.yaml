# Dam break against two boxes and two cylinders.
name: dam_obstacles
size: [2.0, 1.0, 1.0]
resolution: 64
fps: 60
frames: 200
liquid:
  - {shape: box, min: [0.0, 0.0, 0.0], max: [0.5, 0.6, 1.0]}
obstacles:
  - {shape: box, min: [0.95, 0.0, 0.15], max: [1.1, 0.3, 0.4]}
  - {shape: box, min: [1.3, 0.0, 0.6], max: [1.42, 0.25, 0.85]}
  - {shape: cylinder, center: [1.2, 0.0, 0.72], radius: 0.08, height: 0.45, axis: y}
  - {shape: cylinder, center: [1.55, 0.0, 0.3], radius: 0.07, height: 0.4, axis: y}
open_sides: []
motion: null
camera: null         # the renders' camera: {azimuth: 35, elevation: 28, distance: 1.25} (degrees; domain diagonals)
