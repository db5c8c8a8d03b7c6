# A tank at rest: pressure must be rho g h and nothing may move.
name: hydrostatic
size: [1.0, 1.0, 1.0]
resolution: 32
fps: 60
frames: 60
liquid:
  - {shape: box, min: [0.0, 0.0, 0.0], max: [1.0, 0.5, 1.0]}
obstacles: []
open_sides: []
motion: null
camera: null         # the renders' camera: {azimuth: 35, elevation: 28, distance: 1.25} (degrees; domain diagonals)
