# A column of water collapses along a 2 m tank.
name: dam_break
size: [2.0, 1.0, 1.0]
resolution: 64
fps: 60
frames: 200
liquid:
  - {shape: box, min: [0.0, 0.0, 0.0], max: [0.5, 0.6, 1.0]}
obstacles: []
open_sides: []
motion: null
camera: null         # the renders' camera: {azimuth: 35, elevation: 28, distance: 1.25} (degrees; domain diagonals)
