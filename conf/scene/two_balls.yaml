# Two water balls hit the surface (the paper's Fig. 9 top).
name: two_balls
size: [1.0, 1.0, 1.0]
resolution: 64
fps: 60
frames: 150
liquid:
  - {shape: box, min: [0.0, 0.0, 0.0], max: [1.0, 0.25, 1.0]}
  - {shape: sphere, center: [0.33, 0.62, 0.4], radius: 0.13}
  - {shape: sphere, center: [0.68, 0.8, 0.62], radius: 0.11}
obstacles: []
open_sides: []
motion: null
camera: null         # the renders' camera: {azimuth: 35, elevation: 28, distance: 1.25} (degrees; domain diagonals)
