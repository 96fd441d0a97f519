# Paper Fig. 9: the person walks a circle of radius ~1.27 m while turning about
# the vertical axis by 225 degrees (90 -> -135: right, away, left, then back
# towards the camera), at 2.6-5.1 m from the camera.
description: walks a circle, turning 225 degrees about the vertical axis
seed: 11
frames: 100
fps: 20
props:
  - {kind: box, position: [-2.2, 6.5], size: [0.9, 1.2, 0.6],
     texture: {kind: noise, albedo: 0.5, contrast: 0.45, scale: 0.2}}
  - {kind: pillar, position: [2.4, 7.0], size: [0.5, 2.6, 0],
     texture: {kind: stripes, albedo: 0.55, contrast: 0.4, period: 0.12, axis: y, grain: 0.2}}
people:
  - id: 1
    start: [-0.3, 2.6]
    heading_deg: 90
    speed: 1.0
    turn_deg_s: -45
    clothes:
      shirt: {kind: checks, albedo: 0.5, contrast: 0.4, period: 0.06, grain: 0.15}
