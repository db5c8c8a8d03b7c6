# A large water ball hits a pool surface (the paper's Fig. 5).
name: ball_hits_surface
size: [1.0, 1.0, 1.0]
resolution: 64
fps: 60
frames: 150
liquid:
  - {shape: box, min: [0.0, 0.0, 0.0], max: [1.0, 0.4, 1.0]}
  - {shape: sphere, center: [0.5, 0.64, 0.5], radius: 0.18, velocity: [0.0, -1.5, 0.0]}
obstacles: []
open_sides: []
motion: null
camera: null         # the renders' camera: {azimuth: 35, elevation: 28, distance: 1.25} (degrees; domain diagonals)
