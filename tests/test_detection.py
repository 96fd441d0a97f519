"""torchtrack.detection: the stereo check of HOG's proposals, against scenes whose geometry is known.

The fast cases build the disparity of a room by ray casting (a floor, a back wall and an upright
slab standing for a person, a camera at a known height and tilt), so the oracle is the slab's own
projection and its size. The renderer's people and HOG together are in the slow cases
(``tests/test_detect_scenes.py``).
"""
from __future__ import annotations

import math

import pytest
import torch

from torchtrack.camera import Camera, pixel_rays
from torchtrack.config import Config
from torchtrack.detection import (HEAD_CUT, LEAVES, NOT_ON_FLOOR, REASONS, STANDING, STATURE, WIDTH, Detections,
                                  Measurement, Proposals, _persons, box_overlap, measure, propose, verdict)

W, H = 320, 240
WALL_Z = 8.0


def _camera(height: float = 1.2, tilt_deg: float = 5.0) -> Camera:
    return Camera.create(f=300.0, cx=160.0, cy=120.0, baseline=0.12, height=height, tilt=math.radians(tilt_deg))


def _scene(cam: Camera, slabs: list[tuple[float, float, float, float, float]]):
    """Disparity ``(1, H, W)`` of floor, back wall and upright slabs ``(x, z, width, height, lift)`` facing the
    camera (world metres), and each slab's true box ``x0, y0, x1, y1`` (half-open): the pixels that see it,
    grown by 2 px as the renderer's ``init_box``."""
    rays = pixel_rays(cam, H, W)[0]                                     # camera frame, z = 1
    R, c = cam.Q_cw[0, :3, :3], cam.Q_cw[0, :3, 3]
    d_w = rays @ R.T                                                    # world directions
    t_floor = torch.where(d_w[..., 1] < 0, -c[1] / d_w[..., 1], torch.full_like(d_w[..., 1], math.inf))
    t_wall = (WALL_Z - c[2]) / d_w[..., 2]
    t = torch.minimum(t_floor, t_wall)
    which = torch.zeros(H, W, dtype=torch.long)
    for i, (x, z, w, h, lift) in enumerate(slabs, 1):
        ts = (z - c[2]) / d_w[..., 2]
        p = c + ts[..., None] * d_w
        hit = (p[..., 0] - x).abs().le(w / 2) & (p[..., 1] >= lift) & (p[..., 1] <= lift + h) & (ts < t)
        t = torch.where(hit, ts, t)
        which = torch.where(hit, torch.full_like(which, i), which)
    depth = t * rays[..., 2]                                            # Z along the optical axis
    disp = (cam.f * cam.baseline)[0] / depth
    boxes = []
    for i in range(1, len(slabs) + 1):
        ys, xs = torch.nonzero(which == i, as_tuple=True)
        boxes.append((int(xs.min()) - 2, int(ys.min()) - 2, int(xs.max()) + 3, int(ys.max()) + 3))
    return disp[None], boxes


def _hog_like(box, legs_only: bool = False) -> list[float]:
    """A proposal as HOG draws one around a person: the 64 x 128 window whose middle 96 rows hold it
    (``legs_only``: one around the lower half, as HOG often fires on the renderer's legs)."""
    x0, y0, x1, y1 = box
    if legs_only:
        y0 = (y0 + y1) / 2
    h = (y1 - y0) * 128 / 96
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return [cx - h / 4, cy - h / 2, cx + h / 4, cy + h / 2]


def _check(cam, slabs, proposals, cfg=None):
    disp, truth = _scene(cam, slabs)
    prop = Proposals(torch.tensor(proposals, dtype=torch.float32), torch.ones(len(proposals)),
                     torch.zeros(len(proposals), dtype=torch.long))
    cfg = cfg or Config()
    m = measure(cam, disp, torch.ones_like(disp, dtype=torch.bool), prop, cfg)
    return m, verdict(m, cfg), truth


class TestStandingPerson:
    @pytest.mark.parametrize("tilt_deg, height", [(0.0, 1.2), (5.0, 1.2), (20.0, 2.2)])
    @pytest.mark.parametrize("legs_only", [False, True])
    def test_box_depth_and_height_of_a_standing_person(self, tilt_deg, height, legs_only):
        cam = _camera(height, tilt_deg)
        slab = (0.3, 4.5, 0.45, 1.75, 0.0)
        disp, (truth,) = _scene(cam, [slab])
        m, reason, _ = _check(cam, [slab], [_hog_like(truth, legs_only)])
        assert REASONS[int(reason[0])] == REASONS[STANDING]
        assert float(box_overlap(m.box, torch.tensor([truth], dtype=torch.float32))) >= 0.85, (m.box, truth)
        mid = cam.Q_wc[0] @ torch.tensor([0.3, 1.75 / 2, 4.5, 1.0])     # the depth Z of the slab's middle
        assert float(m.depth[0]) == pytest.approx(float(mid[2]), rel=0.05)
        assert float(m.top[0]) == pytest.approx(1.75, abs=0.05)
        assert float(m.width[0]) == pytest.approx(0.45, abs=0.06)
        assert float(m.bottom[0]) <= Config().detect.floor_clearance + 0.1   # the lowest point: the feet

    def test_two_persons_each_in_its_proposal(self):
        cam = _camera()
        slabs = [(-1.0, 3.5, 0.4, 1.6, 0.0), (1.2, 5.5, 0.5, 1.9, 0.0)]
        _, truths = _scene(cam, slabs)
        m, reason, _ = _check(cam, slabs, [_hog_like(b) for b in truths])
        assert (reason == STANDING).all()
        assert torch.diagonal(box_overlap(m.box, torch.tensor(truths, dtype=torch.float32))).min() >= 0.85
        assert m.top.tolist() == pytest.approx([1.6, 1.9], abs=0.05)

    def test_the_feet_reach_the_floor_where_the_legs_have_no_disparity(self):
        cam = _camera()
        slab = (0.0, 4.0, 0.45, 1.7, 0.0)
        disp, (truth,) = _scene(cam, [slab])
        valid = torch.ones_like(disp, dtype=torch.bool)
        valid[:, truth[1] + (truth[3] - truth[1]) * 2 // 3:truth[3], truth[0]:truth[2]] = False   # plain trousers
        prop = Proposals(torch.tensor([_hog_like(truth)]), torch.ones(1), torch.zeros(1, dtype=torch.long))
        m = measure(cam, disp, valid, prop, Config())
        assert int(verdict(m, Config())[0]) == STANDING
        assert abs(float(m.box[0, 3]) - truth[3]) <= 3, (m.box, truth)   # the box still ends at the feet


class TestNotAPerson:
    def _reason(self, slabs, proposal=None, cam=None):
        cam = cam or _camera()
        _, truths = _scene(cam, slabs)
        m, reason, _ = _check(cam, slabs, [proposal or _hog_like(truths[0])])
        return REASONS[int(reason[0])]

    def test_off_the_floor(self):   # a lamp shade hanging in the room
        assert self._reason([(0.0, 6.0, 0.5, 0.8, 1.0)]) == REASONS[NOT_ON_FLOOR]

    def test_too_small(self):       # a box on the floor
        assert self._reason([(0.0, 4.0, 0.5, 0.6, 0.0)]) == REASONS[STATURE]

    def test_too_wide(self):        # a cupboard
        assert self._reason([(0.0, 4.0, 1.6, 1.8, 0.0)]) == REASONS[WIDTH]

    def test_wide_for_its_height(self):   # a crate 1.1 m tall, 0.9 m wide: inside width_max, too wide for 1.1 m
        assert self._reason([(0.0, 4.0, 0.9, 1.1, 0.0)]) == REASONS[WIDTH]
        assert self._reason([(0.0, 4.0, 0.45, 1.1, 0.0)]) == REASONS[STANDING]   # a child of that height

    def test_head_above_the_image(self):
        assert self._reason([(0.0, 1.6, 0.45, 1.75, 0.0)]) == REASONS[HEAD_CUT]

    def test_the_wall_alone(self):  # a window over the bare wall: the depth layer fills it
        cam = _camera()
        m, reason, _ = _check(cam, [], [[100.0, 20.0, 160.0, 140.0]])
        assert REASONS[int(reason[0])] == REASONS[LEAVES]


def test_proposals_of_a_blank_image_none():
    p = propose(torch.full((1, 120, 160), 90.0), Config())
    assert p.boxes.shape == (0, 4) and p.score.shape == (0,) and p.frame.shape == (0,)


def test_persons_one_per_person_across_frames_and_partial_boxes():
    """Boxes of one person in several frames, a full and a partial one, are one person (overlap >= 0.5,
    directly or through another); its box comes from the earliest frame, the one with the head seen."""
    boxes = torch.tensor([[84.0, 118, 136, 229],    # frame 2, legs: overlaps the full box by 0.44 only
                          [78.0, 79, 131, 235],     # frame 0, full
                          [77.0, 32, 131, 241],     # frame 0, full with the head: the one kept
                          [83.0, 83, 130, 232],     # frame 1
                          [244.0, 93, 277, 251]])   # another person, frame 1
    n = len(boxes)
    prop = Proposals(boxes, torch.tensor([0.43, 0.02, 0.22, 0.15, 0.1]), torch.tensor([2, 0, 0, 1, 1]))
    top = torch.tensor([1.1, 1.3, 1.7, 1.3, 1.6])
    m = Measurement(boxes, torch.ones(n, dtype=torch.bool), torch.zeros(n, dtype=torch.bool),
                    torch.zeros(n, dtype=torch.bool), torch.full((n,), 5.0), top, torch.zeros(n), torch.full((n,), 0.4))
    persons = _persons(prop, m, torch.ones(n, dtype=torch.bool))
    assert [p.box for p in persons] == [(77.0, 32.0, 131.0, 241.0), (244.0, 93.0, 277.0, 251.0)]
    assert [(p.frame, p.frames) for p in persons] == [(0, 3), (1, 1)]


def test_describe_says_what_was_seen():
    text = Detections([], 3, 0, {}).describe()
    assert text == "no standing person found in frames 0-2: HOG proposed no upright person"
    text = Detections([], 1, 3, {REASONS[NOT_ON_FLOOR]: 1, REASONS[LEAVES]: 2}).describe()
    assert text == ("no standing person found in frame 0: HOG proposed 3 upright person(s), the stereo check "
                    "rejected them (2 the depth layer leaves the window, 1 not standing on the floor)")


def test_real_person_sitting_close(data_root):
    """oakd-selfie: a real person seated 0.6-0.8 m from the camera (no floor in view; the camera height
    guessed as in tests/test_real_person.py). Whatever the outcome, it is a box on the person or the
    clear "no standing person" message, never a crash or a target elsewhere."""
    import json

    import cv2
    import numpy as np

    d = data_root / "oakd-selfie"
    if not d.is_dir():
        pytest.skip(f"{d} not found")
    calib = json.loads((d / "stereodemo_calibration.json").read_text())
    pair = [torch.from_numpy(cv2.resize(cv2.imread(str(d / f"selfie_{side}.png"), cv2.IMREAD_GRAYSCALE), (320, 240),
                                        interpolation=cv2.INTER_AREA).astype(np.float32))
            for side in ("left", "right")]
    fx, cx, cy = (float(calib[k]) for k in ("fx", "cx0", "cy"))
    cam = Camera.create(f=fx / 2, cx=cx / 2, cy=cy / 2, baseline=float(calib["baseline_meters"]), height=1.1, tilt=0.0)
    from torchtrack.detection import detect

    det = detect(pair[0][None].repeat(3, 1, 1), pair[1][None].repeat(3, 1, 1), cam, Config())
    person = torch.tensor([[120.0, 40.0, 290.0, 240.0]])     # head and torso (tests/test_real_person.py)
    for p in det.persons:
        assert float(box_overlap(torch.tensor([p.box]), person)) >= 0.3, p
    if not det.persons:
        assert det.describe().startswith("no standing person found in frames 0-2: HOG proposed ")
    # Today: the person is seen down to the image's bottom edge, 0.8-1.1 m above the floor guessed,
    # so not standing on it.
    assert not det.persons and REASONS[NOT_ON_FLOOR] in det.rejected, det
