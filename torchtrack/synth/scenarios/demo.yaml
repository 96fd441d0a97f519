# A short scene to try things out: one person walks diagonally across the room,
# turning slowly, past a box.
description: one person walks diagonally past a box, turning slowly (30 frames)
seed: 7
frames: 30
fps: 25
props:
  - {kind: box, position: [-1.6, 6.0], size: [0.8, 1.0, 0.6],
     texture: {kind: stripes, albedo: 0.55, contrast: 0.45, period: 0.15, axis: x}}
people:
  - id: 1
    start: [-0.8, 3.2]
    heading_deg: 60
    speed: 1.1
    turn_deg_s: -10
