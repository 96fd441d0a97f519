"""Persons found in the first frames (``init: detect``): HOG proposes upright persons, stereo keeps the standing ones.

Not in the paper, which starts its targets from motion (docs/method.md section 12).
For a sequence with neither rectangles nor motion, the targets are found here and
become rectangles of the first frame, exactly as if written in ``init.yaml``: the
tracker sees boxes and nothing new.

1. **Proposals.** OpenCV's HOG people detector (Dalal & Triggs 2005; its linear
   SVM ships inside OpenCV) on each of the first ``detect.frames`` left images.
   Its 64 x 128 window holds a person about 96 px tall and the detector only
   shrinks the image, so the image is first resized by ``96 / (min_height H)``:
   a person ``min_height`` of the image's height or taller is seen (2x for
   240 rows with the default 0.2). A low ``hit_threshold`` lets many windows
   through: the stereo check is the stricter test.
2. **The person in a proposal.** Pixels with valid disparity, further than
   ``floor_clearance`` above the floor (the floor at a person's feet has the
   feet's disparity), within ``depth_tol`` of the dominant depth of the
   window's torso part (:func:`~torchtrack.initialisation.depth_mode`), and
   8-connected there to that part, inside the window grown by a tenth of its
   size. Their rows and columns with enough pixels give a tight box, the
   rectangle of ``init.yaml`` (grown by :data:`MARGIN` px, as the renderer's
   ``init_box``).
3. **A standing person.** At the dominant depth the box's top row is the head
   top and its bottom row the lowest point seen; their heights above the floor
   (the calibration's camera pose) and the box's width in metres decide: the
   head top within ``[init.stature_min, init.stature_max]`` and below the
   image's top edge, the lowest point at most ``feet_max`` above the floor
   (where the image's bottom edge cuts the person, at most half the head-top
   height), the width within ``[width_min, width_max]`` and at most
   ``width_share_max`` of the head-top height.
4. **Persons.** The standing persons of all frames, the best HOG score first;
   one whose box overlaps a kept one's by at least :data:`SAME_PERSON`
   (intersection over union) is that person again. Each person's box is the one
   of the earliest frame it was found in, and the persons are ordered left to
   right (target ids 1, 2, ...).

Example:
    >>> import torch
    >>> from torchtrack.camera import Camera
    >>> from torchtrack.config import Config
    >>> cam = Camera.create(f=300.0, cx=160.0, cy=120.0, baseline=0.12, height=1.2, tilt=0.0)
    >>> disp = torch.full((1, 240, 320), 36.0 / 6.0)        # a wall 6 m away
    >>> disp[:, 75:210, 140:170] = 36.0 / 4.0                # 4 m away, 0.4 m wide, 1.8 m tall on the floor
    >>> stand = Proposals(torch.tensor([[120.0, 60.0, 190.0, 220.0]]), torch.tensor([1.0]), torch.tensor([0]))
    >>> m = measure(cam, disp, torch.ones_like(disp, dtype=torch.bool), stand, Config())
    >>> m.box.tolist(), [round(v, 2) for v in (m.depth.item(), m.top.item(), m.bottom.item(), m.width.item())]
    ([[138.0, 73.0, 172.0, 212.0]], [4.0, 1.8, 0.11, 0.4])
    >>> REASONS[int(verdict(m, Config())[0])]
    'a standing person'
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from torchtrack.camera import Camera, back_project, project, transform_points
from torchtrack.config import Config
from torchtrack.initialisation import depth_mode, first_row
from torchtrack.matching import disparity

__all__ = ["Proposals", "Measurement", "Person", "Detections", "REASONS", "MARGIN", "SAME_PERSON",
           "propose", "search_windows", "measure", "verdict", "detect", "box_overlap"]

HOG_PERSON_PX = 96.0   # height of a person in HOG's 64 x 128 detection window (INRIA training crops)
MARGIN = 2             # px the tight box is grown by on each side (the renderer's init_box margin)
SAME_PERSON = 0.5      # boxes overlapping more (intersection over union) are one person
# The search window: the proposal grown by these shares of its width (left, right) and height (up, down).
# Up by its height: on the renderer's blocky people HOG often fires on the legs alone, a window half
# the person's height.
_GROW = (-0.5, -1.0, 0.5, 0.1)
_TORSO = ((1 / 3, 2 / 3), (0.2, 0.5))   # the torso part of a proposal: columns, rows (shares of the window)
_MIN_ROW_PX = 2        # rows and columns of the person with fewer pixels do not count (stray matches)

_FAR = 100.0           # m; depths beyond are clamped there for the dominant depth's histogram

REASONS = ("a standing person", "no depth layer in the window", "the depth layer leaves the window",
           "head cut by the image's top edge", "head-top height not a person's", "not standing on the floor",
           "width not a person's")
STANDING, NO_DEPTH, LEAVES, HEAD_CUT, STATURE, NOT_ON_FLOOR, WIDTH = range(len(REASONS))


class Proposals(NamedTuple):
    """HOG's upright persons: ``boxes (P, 4)`` ``x0, y0, x1, y1`` (``x0 <= u < x1``, image pixels),
    ``score (P,)`` the SVM margins and ``frame (P,)`` long, the frame of each."""

    boxes: Tensor
    score: Tensor
    frame: Tensor


class Measurement(NamedTuple):
    """What the stereo disparity says of each proposal, all ``(P, ...)``.

    Attributes:
        box: ``(P, 4)`` the tight box of the person's pixels, grown by :data:`MARGIN`, in the
            ``init.yaml`` convention (``x0 <= u < x1``); the proposal's where ``found`` is False.
        found: a depth layer with pixels on enough rows and columns.
        leaves: that layer reaches the search window's top or a side (not the image's edge).
        head_cut: its top is the image's first row with disparity (the head may be above the image).
        depth: m, the dominant depth ``Z`` of the person.
        top, bottom: m above the floor, the head top (the box's top row) and the lowest point seen.
        width: m, the box's width at ``depth``.
    """

    box: Tensor
    found: Tensor
    leaves: Tensor
    head_cut: Tensor
    depth: Tensor
    top: Tensor
    bottom: Tensor
    width: Tensor


class Person(NamedTuple):
    """One person found: ``box`` (the ``init.yaml`` rectangle ``x0, y0, x1, y1``), the ``frame`` it
    is from, HOG's ``score``, and the stereo's ``depth`` (m), ``height`` (head top above the floor, m),
    ``width`` (m); ``frames`` is how many of the frames searched found it."""

    box: tuple[float, float, float, float]
    frame: int
    score: float
    depth: float
    height: float
    width: float
    frames: int

    def to_dict(self) -> dict:
        """The ``summary.json`` record of the detection."""
        return {"frame": self.frame, "score": round(self.score, 3), "depth_m": round(self.depth, 3),
                "height_m": round(self.height, 3), "width_m": round(self.width, 3), "frames_found": self.frames}


class Detections(NamedTuple):
    """The result of :func:`detect`: the ``persons`` left to right, the number of frames searched,
    of HOG ``proposals``, and ``rejected`` (reason -> number of proposals, see :data:`REASONS`)."""

    persons: list[Person]
    frames: int
    proposals: int
    rejected: dict[str, int]

    def describe(self) -> str:
        """One line: what was found, or why nothing was (the "no standing person" message)."""
        where = "frame 0" if self.frames == 1 else f"frames 0-{self.frames - 1}"
        if self.persons:
            return f"{len(self.persons)} standing person(s) found in {where}"
        if not self.proposals:
            return f"no standing person found in {where}: HOG proposed no upright person"
        why = ", ".join(f"{n} {reason}" for reason, n in sorted(self.rejected.items(), key=lambda kv: -kv[1]))
        return (f"no standing person found in {where}: HOG proposed {self.proposals} upright person(s), "
                f"the stereo check rejected them ({why})")


# ---------------------------------------------------------------- proposals


def _hog():
    import cv2

    if not hasattr(cv2, "HOGDescriptor"):
        raise RuntimeError(f"OpenCV {cv2.__version__} has no HOG people detector: install "
                           f"opencv-contrib-python-headless (docs/design.md, 'OpenCV')")
    hog = cv2.HOGDescriptor()
    hog.setSVMDetector(cv2.HOGDescriptor.getDefaultPeopleDetector())
    return hog


def propose(images: Tensor, cfg: Config) -> Proposals:
    """HOG's upright persons in each of ``images (N, H, W)`` (grey levels 0..255), step 1.

    Example:
        >>> p = propose(torch.full((2, 120, 160), 128.0), Config())   # a blank image holds no one
        >>> p.boxes.shape, p.frame.tolist()
        (torch.Size([0, 4]), [])
    """
    import cv2

    dc = cfg.detect
    N, H, W = images.shape
    factor = HOG_PERSON_PX / (dc.min_height * H)
    size = (max(round(W * factor), 64), max(round(H * factor), 128))
    sx, sy = size[0] / W, size[1] / H
    hog = _hog()
    boxes, score, frame = [], [], []
    for t, img in enumerate(images.round().clamp(0, 255).to(torch.uint8).cpu().numpy()):
        big = cv2.resize(img, size, interpolation=cv2.INTER_LINEAR) if size != (W, H) else img
        rects, weights = hog.detectMultiScale(big, hitThreshold=dc.hit_threshold, winStride=(8, 8),
                                              padding=(16, 16), scale=1.05)
        for (x, y, w, h), s in zip(np.asarray(rects).reshape(-1, 4), np.asarray(weights).reshape(-1)):
            boxes.append([x / sx, y / sy, (x + w) / sx, (y + h) / sy])
            score.append(float(s))
            frame.append(t)
    dev = images.device
    return Proposals(torch.tensor(boxes, dtype=torch.float32, device=dev).reshape(-1, 4),
                     torch.tensor(score, dtype=torch.float32, device=dev),
                     torch.tensor(frame, dtype=torch.long, device=dev))


# ---------------------------------------------------------------- the stereo check


def _world(cam: Camera, uv: Tensor, depth: Tensor) -> Tensor:
    """World points ``(P, ..., 3)`` of the pixels ``uv (P, ..., 2)`` at depth ``depth (P, ...)`` (``Y``: the
    height above the floor)."""
    return transform_points(cam.Q_cw.reshape((-1,) + (1,) * (depth.dim() - 1) + (4, 4)), back_project(cam, uv, depth))


def _height_at(cam: Camera, uv: Tensor, axis: Tensor) -> Tensor:
    """``(P, K)`` heights above the floor where the rays of the pixels ``uv (P, K, 2)`` pass (horizontally)
    nearest to the vertical lines through ``axis (P, 3)`` (world points)."""
    centre = cam.Q_cw[:, None, :3, 3]                                                          # (P, 1, 3)
    ray = _world(cam, uv, torch.ones_like(uv[..., 0])) - centre                                 # (P, K, 3)
    flat = torch.tensor([1.0, 0.0, 1.0], dtype=ray.dtype, device=ray.device)
    lam = ((axis[:, None] - centre) * ray * flat).sum(-1) / (ray * ray * flat).sum(-1).clamp_min(1e-12)
    return centre[..., 1] + lam * ray[..., 1]


def _row_of(cam: Camera, p_w: Tensor) -> Tensor:
    """``(P,)`` the image row of the world points ``p_w (P, 3)`` (``inf`` behind the camera)."""
    p_c = transform_points(cam.Q_wc, p_w)
    row = project(cam, p_c)[..., 1]
    return torch.where(p_c[..., 2] > 0, row, torch.full_like(row, math.inf))


def _window(boxes: Tensor, shares: tuple[tuple[float, float], tuple[float, float]], u: Tensor, v: Tensor) -> Tensor:
    """``(P, H, W)`` bool: the part ``shares`` ((columns), (rows)) of each of ``boxes (P, 4)``."""
    b = boxes[:, :, None, None]
    w, h = b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]
    (c0, c1), (r0, r1) = shares
    return (u >= b[:, 0] + c0 * w) & (u < b[:, 0] + c1 * w) & (v >= b[:, 1] + r0 * h) & (v < b[:, 1] + r1 * h)


def _connected(seed: Tensor, allowed: Tensor) -> Tensor:
    """The pixels of ``allowed (P, h, w)`` 8-connected within it to a pixel of ``seed``
    (:func:`~torchtrack.initialisation.connected_to`'s region, labelled by OpenCV: a wall that fills a
    window takes hundreds of dilations)."""
    import cv2

    out = torch.zeros_like(allowed)
    for i, (s, a) in enumerate(zip(seed.cpu().numpy(), allowed.cpu().numpy())):
        _, labels = cv2.connectedComponents(a.astype(np.uint8), connectivity=8)
        keep = np.unique(labels[s & a])
        out[i] = torch.from_numpy(np.isin(labels, keep[keep > 0])).to(out.device)
    return out


def _extent(mask: Tensor, n: int) -> tuple[Tensor, Tensor, Tensor]:
    """First and last row ``(P,)`` of ``mask (P, R, C)`` with more than ``n`` pixels, and whether there is one."""
    lo, ok = first_row(mask, n)
    hi, _ = first_row(mask.flip(-2), n)
    return lo, mask.shape[-2] - 1 - hi, ok


def search_windows(prop: Proposals, size: tuple[int, int]) -> Tensor:
    """``(P, 4)`` the integer pixel window ``x0, y0, x1, y1`` (half-open) each proposal's person is
    looked for in: the proposal grown by a tenth of its size on each side, inside the ``(H, W)`` image."""
    H, W = size
    b = prop.boxes
    grow = torch.cat([b[:, 2:] - b[:, :2]] * 2, -1) * torch.tensor(_GROW, device=b.device)
    win = torch.cat([(b[:, :2] + grow[:, :2]).floor(), (b[:, 2:] + grow[:, 2:]).ceil()], -1)
    return torch.minimum(win.clamp_min(0), torch.tensor([W, H, W, H], dtype=b.dtype, device=b.device)).long()


def measure(cam: Camera, disp: Tensor, disp_valid: Tensor, prop: Proposals, cfg: Config) -> Measurement:
    """The person in each proposal (step 2) and its size and height above the floor (step 3's figures).

    Args:
        cam: the sequence's camera (a batch of one).
        disp, disp_valid: ``(N, H, W)`` the matcher's disparity of the frames searched (it is
            read inside the :func:`search_windows` only).
        prop: the proposals; ``prop.frame`` indexes ``disp``.
        cfg: ``detect`` and ``init.init_disp`` (the width of the depth histogram's peak).
    """
    dc = cfg.detect
    P = prop.boxes.shape[0]
    _, H, W = disp.shape
    dev, dtype = disp.device, disp.dtype
    cam = cam.to(dtype=dtype).index(torch.zeros(P, dtype=torch.long, device=dev))
    fb = (cam.f * cam.baseline)[:, None, None]
    # Everything on the crop that holds every search window.
    win = search_windows(prop, (H, W))
    x_lo, y_lo = (int(win[:, 0].min()), int(win[:, 1].min())) if P else (0, 0)
    x_hi, y_hi = (int(win[:, 2].max()), int(win[:, 3].max())) if P else (0, 0)
    v, u = torch.meshgrid(torch.arange(y_lo, y_hi, dtype=dtype, device=dev),
                          torch.arange(x_lo, x_hi, dtype=dtype, device=dev), indexing="ij")
    d = disp[prop.frame, y_lo:y_hi, x_lo:x_hi]
    valid = disp_valid[prop.frame, y_lo:y_hi, x_lo:x_hi] & (d > 0)                        # (P, h, w)
    z = fb / torch.where(valid, d, torch.ones_like(d))
    above = valid & (_world(cam, torch.stack([u, v], -1).expand(*z.shape, 2), z)[..., 1] > dc.floor_clearance)
    boxes = prop.boxes.to(dtype)
    torso = _window(boxes, _TORSO, u, v) & above
    # The dominant depth of the torso part (far points, clamped, gather at _FAR: never a person's).
    z_m = depth_mode(z.clamp(max=_FAR).reshape(P, -1), torso.reshape(P, -1), dc.depth_tol, "mode")
    w = win.to(dtype)[:, :, None, None]
    search = (u >= w[:, 0]) & (u < w[:, 2]) & (v >= w[:, 1]) & (v < w[:, 3])
    layer = above & search & ((z - z_m[:, None, None]).abs() < dc.depth_tol)
    person = _connected(torso & layer, layer)
    y0, y1, rows_ok = _extent(person, _MIN_ROW_PX)
    x0, x1, cols_ok = _extent(person.transpose(-1, -2), _MIN_ROW_PX)
    y0, y1, x0, x1 = (c.to(dtype) + o for c, o in ((y0, y_lo), (y1, y_lo), (x0, x_lo), (x1, x_lo)))
    found = rows_ok & cols_ok & torso.flatten(1).any(-1)
    # The person's vertical axis: through the box's middle at the dominant depth. The heights of the
    # top and bottom rows are where their rays pass it (a tilted camera sees a standing person's head
    # nearer than the feet); the feet stand on the floor there, and the box reaches down to that row
    # (legs without texture have no disparity; the floor clearance).
    centre = 0.5 * (x0 + x1)
    axis = _world(cam, torch.stack([centre, 0.5 * (y0 + y1)], -1), z_m)                           # (P, 3)
    top, bottom = _height_at(cam, torch.stack([torch.stack([centre, y0], -1), torch.stack([centre, y1], -1)], 1),
                             axis).unbind(-1)
    floor_row = _row_of(cam, axis * torch.tensor([1.0, 0.0, 1.0], dtype=dtype, device=dev))
    y1 = torch.maximum(y1, torch.where(torch.isfinite(floor_row), floor_row.ceil() - 1, y1))
    # A person stands inside the window; a layer that reaches its top or a side (where that is not
    # the image's edge) is a wall or the floor.
    wf = win.to(dtype)
    head_cut = y0 <= cfg.matching.sad_window // 2 + 1
    leaves = (((y0 <= wf[:, 1]) & (wf[:, 1] > 0)) | ((x0 <= wf[:, 0]) & (wf[:, 0] > 0))
              | ((x1 >= wf[:, 2] - 1) & (wf[:, 2] < W)))
    tight = torch.stack([x0 - MARGIN, y0 - MARGIN, x1 + 1 + MARGIN, y1 + 1 + MARGIN], -1)
    tight = torch.minimum(tight.clamp_min(0), torch.tensor([W, H, W, H], dtype=dtype, device=dev))
    box = torch.where(found[:, None], tight, boxes)
    width = (x1 - x0 + 1) * z_m / cam.f
    return Measurement(box, found, leaves, head_cut, z_m, top, bottom, width)


def verdict(m: Measurement, cfg: Config) -> Tensor:
    """``(P,)`` int8 index into :data:`REASONS` (0: a standing person) of each measurement, step 3."""
    dc, ic = cfg.detect, cfg.init
    on_floor = m.bottom <= dc.lowest_max * m.top
    checks = [(~m.found, NO_DEPTH), (m.leaves, LEAVES), (m.head_cut, HEAD_CUT),
              ((m.top < ic.stature_min) | (m.top > ic.stature_max), STATURE), (~on_floor, NOT_ON_FLOOR),
              ((m.width < dc.width_min) | (m.width > dc.width_max)
               | (m.width > dc.width_share_max * m.top), WIDTH)]
    reason = torch.zeros(m.found.shape, dtype=torch.int8, device=m.found.device)
    for bad, code in reversed(checks):   # the first failed check in the list names the reason
        reason = torch.where(bad, torch.tensor(code, dtype=torch.int8, device=reason.device), reason)
    return reason


# ---------------------------------------------------------------- persons


def box_overlap(a: Tensor, b: Tensor) -> Tensor:
    """Intersection over union ``(P, Q)`` of boxes ``a (P, 4)`` and ``b (Q, 4)`` (``x0, y0, x1, y1``).

    Example:
        >>> box_overlap(torch.tensor([[0.0, 0, 10, 10]]), torch.tensor([[5.0, 0, 15, 10], [20.0, 0, 30, 10]]))
        tensor([[0.3333, 0.0000]])
    """
    lo = torch.maximum(a[:, None, :2], b[None, :, :2])
    hi = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (hi - lo).clamp_min(0).prod(-1)
    area_a = (a[:, 2:] - a[:, :2]).clamp_min(0).prod(-1)
    area_b = (b[:, 2:] - b[:, :2]).clamp_min(0).prod(-1)
    return inter / (area_a[:, None] + area_b[None, :] - inter).clamp_min(1e-9)


def _persons(prop: Proposals, m: Measurement, standing: Tensor) -> list[Person]:
    """Step 4: the standing measurements grouped into persons, left to right."""
    idx = standing.nonzero()[:, 0]
    same = box_overlap(m.box[idx], m.box[idx]) >= SAME_PERSON
    for _ in range(len(idx).bit_length()):   # directly or through others: the transitive closure
        same = (same.float() @ same.float()) > 0
    groups = {tuple(row.nonzero()[:, 0].tolist()) for row in same}
    persons = []
    for g in groups:
        g = [int(idx[i]) for i in g]
        first = min(g, key=lambda i: (int(prop.frame[i]), -float(m.top[i])))
        persons.append(Person(tuple(float(c) for c in m.box[first].tolist()), int(prop.frame[first]),
                              float(prop.score[first]), float(m.depth[first]), float(m.top[first]),
                              float(m.width[first]), len({int(prop.frame[i]) for i in g})))
    return sorted(persons, key=lambda p: (p.box[0] + p.box[2], p.box[1]))


def detect(left: Tensor, right: Tensor, cam: Camera, cfg: Config) -> Detections:
    """The standing persons of one sequence's first frames (steps 1-4).

    Args:
        left, right: ``(N, H, W)`` float32 images of the frames to search (grey levels 0..255),
            normally the first ``cfg.detect.frames``.
        cam: the sequence's camera (a batch of one; its pose gives the floor).
        cfg: configuration (``detect``, ``init``, ``matching``).

    Returns:
        :class:`Detections`; ``persons`` empty when no standing person was found
        (:meth:`Detections.describe` says why).
    """
    prop = propose(left, cfg)
    if prop.boxes.shape[0] == 0:
        return Detections([], left.shape[0], 0, {})
    frames = torch.unique(prop.frame)
    at = torch.searchsorted(frames, prop.frame)
    win = search_windows(prop, tuple(left.shape[-2:]))
    roi = torch.stack([torch.cat([win[at == i, :2].amin(0), win[at == i, 2:].amax(0)]) for i in range(len(frames))])
    res = disparity(left[frames], right[frames], cfg, roi)   # inside the search windows only
    m = measure(cam.to(left.device), res.disp, res.disp_valid, prop._replace(frame=at), cfg)
    reason = verdict(m, cfg)
    rejected: dict[str, int] = {}
    for r in reason[reason != STANDING].tolist():
        rejected[REASONS[r]] = rejected.get(REASONS[r], 0) + 1
    return Detections(_persons(prop, m, reason == STANDING), left.shape[0], prop.boxes.shape[0], rejected)
