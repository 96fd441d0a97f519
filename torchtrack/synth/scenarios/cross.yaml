# Paper Fig. 11, frames 7-16: a second person at a similar depth (0.4 m
# behind) walks the other way and passes the target around frame 45; their
# image motions are opposite, so flow separates them.
description: another person at similar depth walks the other way past the target
seed: 12
frames: 90
fps: 25
props:
  - {kind: box, position: [-2.0, 6.8], size: [1.0, 0.9, 0.6],
     texture: {kind: checks, albedo: 0.5, contrast: 0.35, period: 0.15}}
people:
  - id: 1
    start: [-1.7, 4.0]
    heading_deg: 90
    speed: 0.95
    clothes:
      shirt: {kind: noise, albedo: 0.55, contrast: 0.55, scale: 0.08}
  - id: 2
    start: [1.9, 4.4]
    heading_deg: -90
    speed: 1.05
    phase_deg: 120
