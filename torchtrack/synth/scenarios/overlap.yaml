# Paper Fig. 11, frames 165-195: a second person with the same velocity
# (1 m/s to the right) walks 1.8 m further away; in the image it starts just
# ahead of the target, is covered by it in the middle frames and falls behind.
# The image motions are alike, the disparities (10.6 vs 6.9 px) are not.
description: another person with the same velocity at a different depth overlaps the target
seed: 13
frames: 90
fps: 30
props:
  - {kind: pillar, position: [-2.6, 7.0], size: [0.5, 2.6, 0],
     texture: {kind: noise, albedo: 0.55, contrast: 0.4, scale: 0.15}}
people:
  - id: 1
    start: [-1.5, 3.4]
    heading_deg: 90
    speed: 1.0
    clothes:
      shirt: {kind: stripes, albedo: 0.5, contrast: 0.45, period: 0.05, axis: x, grain: 0.2}
  - id: 2
    start: [-1.5, 5.2]
    heading_deg: 90
    speed: 1.0
    phase_deg: 200
