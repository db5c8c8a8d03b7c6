# A flood over hilly ground through city blocks, open on three sides (Fig. 12 middle).
name: flood_city
size: [2.0, 0.6, 1.2]
resolution: 64
fps: 60
frames: 200
liquid:
  - {shape: box, min: [0.0, 0.0, 0.0], max: [0.4, 0.45, 1.2]}
obstacles:
  - shape: heightfield      # gentle hills, heights in metres on a 5 x 4 lattice (x by z)
    min: [0.45, 0.0]
    max: [2.0, 1.2]
    heights: [[0.00, 0.02, 0.03, 0.00], [0.03, 0.06, 0.04, 0.02], [0.02, 0.05, 0.07, 0.03],
              [0.04, 0.03, 0.05, 0.06], [0.01, 0.02, 0.03, 0.02]]
  - {shape: box, min: [0.8, 0.0, 0.15], max: [0.95, 0.22, 0.35]}
  - {shape: box, min: [0.8, 0.0, 0.55], max: [0.95, 0.3, 0.7]}
  - {shape: box, min: [0.8, 0.0, 0.9], max: [0.95, 0.18, 1.05]}
  - {shape: box, min: [1.2, 0.0, 0.3], max: [1.35, 0.26, 0.5]}
  - {shape: box, min: [1.2, 0.0, 0.75], max: [1.35, 0.2, 0.95]}
  - {shape: cylinder, center: [1.6, 0.0, 0.6], radius: 0.08, height: 0.3, axis: y}
open_sides: [x+, z-, z+]
motion: null
camera: null         # the renders' camera: {azimuth: 35, elevation: 28, distance: 1.25} (degrees; domain diagonals)
