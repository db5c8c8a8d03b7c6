# A ball of water falls into a pool.
name: drop
size: [1.0, 1.0, 1.0]
resolution: 64
fps: 60
frames: 150
liquid:
  - {shape: box, min: [0.0, 0.0, 0.0], max: [1.0, 0.3, 1.0]}
  - {shape: sphere, center: [0.5, 0.75, 0.5], radius: 0.12}
obstacles: []
open_sides: []
motion: null
camera: null         # the renders' camera: {azimuth: 35, elevation: 28, distance: 1.25} (degrees; domain diagonals)
