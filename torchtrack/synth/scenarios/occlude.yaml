# The person walks to the right at 4 m and passes behind a pillar standing
# at 2.6 m: the torso is partly hidden for about 30 frames and wholly hidden
# for about 10 (around frame 45).
description: passes behind a pillar for several frames
seed: 15
frames: 90
fps: 25
props:
  - {kind: pillar, position: [0.1, 2.6], size: [0.6, 2.8, 0],
     texture: {kind: noise, albedo: 0.45, contrast: 0.5, scale: 0.12}}
  - {kind: box, position: [2.2, 6.8], size: [0.9, 1.0, 0.6],
     texture: {kind: checks, albedo: 0.5, contrast: 0.35, period: 0.12}}
people:
  - id: 1
    start: [-1.6, 4.0]
    heading_deg: 90
    speed: 0.95
    clothes:
      shirt: {kind: checks, albedo: 0.5, contrast: 0.45, period: 0.07, grain: 0.15}
