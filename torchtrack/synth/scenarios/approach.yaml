# Large motion along the optical axis: the person walks towards the camera
# from 5.6 m to 2.2 m (disparity 6.4 -> 16.4 px), facing it.
description: walks along the optical axis from far to near, towards the camera
seed: 14
frames: 90
fps: 25
props:
  - {kind: box, position: [-1.8, 6.5], size: [0.8, 1.1, 0.6],
     texture: {kind: stripes, albedo: 0.5, contrast: 0.45, period: 0.1, axis: x, grain: 0.2}}
  - {kind: box, position: [1.9, 7.0], size: [1.0, 0.7, 0.5],
     texture: {kind: noise, albedo: 0.5, contrast: 0.45, scale: 0.2}}
people:
  - id: 1
    start: [0.2, 5.6]
    heading_deg: 178
    speed: 0.95
    clothes:
      shirt: {kind: noise, albedo: 0.5, contrast: 0.5, scale: 0.06}
