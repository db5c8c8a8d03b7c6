# A block of water pours down two steps (the paper's Fig. 12 top).
name: pour_steps
size: [2.0, 1.0, 1.0]
resolution: 64
fps: 60
frames: 200
liquid:
  - {shape: box, min: [0.0, 0.5, 0.0], max: [0.45, 0.9, 1.0]}
obstacles:
  - {shape: box, min: [0.0, 0.0, 0.0], max: [0.7, 0.5, 1.0]}
  - {shape: box, min: [0.7, 0.0, 0.0], max: [1.3, 0.25, 1.0]}
open_sides: []
motion: null
camera: null         # the renders' camera: {azimuth: 35, elevation: 28, distance: 1.25} (degrees; domain diagonals)
