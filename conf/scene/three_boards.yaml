# Water shuttles down among three staggered boards (the paper's Fig. 1 middle).
name: three_boards
size: [1.0, 1.5, 1.0]
resolution: 64
fps: 60
frames: 200
liquid:
  - {shape: box, min: [0.0, 1.15, 0.0], max: [0.45, 1.45, 1.0]}
obstacles:
  - {shape: box, min: [0.0, 1.0, 0.0], max: [0.7, 1.06, 1.0]}
  - {shape: box, min: [0.3, 0.65, 0.0], max: [1.0, 0.71, 1.0]}
  - {shape: box, min: [0.0, 0.3, 0.0], max: [0.7, 0.36, 1.0]}
open_sides: []
motion: null
camera: null         # the renders' camera: {azimuth: 35, elevation: 28, distance: 1.25} (degrees; domain diagonals)
