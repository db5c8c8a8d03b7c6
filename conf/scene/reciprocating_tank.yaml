# A tank moved sinusoidally left and right without stop (the paper's Fig. 13). The motion
# is applied in the tank's frame, as the body force -a_tank(t).
name: reciprocating_tank
size: [1.0, 0.6, 0.4]
resolution: 48
fps: 60
frames: 300
liquid:
  - {shape: box, min: [0.0, 0.0, 0.0], max: [1.0, 0.25, 0.4]}
obstacles: []
open_sides: []
motion: {axis: x, amplitude: 0.05, period: 1.5}
camera: null         # the renders' camera: {azimuth: 35, elevation: 28, distance: 1.25} (degrees; domain diagonals)
