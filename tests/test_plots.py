"""Pictures: the overlay draws each target's model at its own size."""
import numpy as np
import torch

from torchtrack import plots
from torchtrack.camera import Camera
from torchtrack.config import Config


def _outline_rows(pic):
    white = (pic >= 200).all(-1)   # the outline is drawn white (anti-aliased), the marks in cyan
    rows = np.flatnonzero(white.any(-1))
    return rows.max() - rows.min() + 1


def test_overlay_outline_follows_the_size():
    cam = Camera.create(f=200.0, cx=80.0, cy=60.0, baseline=0.12, height=1.2, tilt=0.0)
    image = np.full((120, 160), 60, np.uint8)
    regions = np.zeros((1, 120, 160), bool)
    model = Config().model
    heights = {}
    for s in (1.0, 0.7):
        # A person s times the model's size standing on the floor, 3 m away.
        pose = torch.tensor([[0.0, np.pi, 0.0, 0.0, s * (model.stature - 0.28 - 0.04 - 0.24), 3.0]])
        pic = plots.overlay_frame(image, cam, pose, regions, model, sizes=[s])
        heights[s] = _outline_rows(pic)
    # Head and torso span 0.84 s m: 56 px at s = 1 and 39 px at s = 0.7 (the marks add a few).
    assert abs(heights[1.0] - 56) <= 4 and abs(heights[0.7] - 39) <= 4, heights
