# The first standing-wave mode of a tank: surface y = depth + a cos(pi x / L).
# Linear theory: omega^2 = g k tanh(k depth), k = pi / L  (T = 1.319 s here).
name: sloshing
size: [1.0, 0.6, 0.2]
resolution: 64
fps: 60
frames: 300
liquid:
  - {shape: wave, depth: 0.3, amplitude: 0.03, axis: x, mode: 1}
obstacles: []
open_sides: []
motion: null
camera: null         # the renders' camera: {azimuth: 35, elevation: 28, distance: 1.25} (degrees; domain diagonals)
