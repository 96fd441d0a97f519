"""Unrectified cameras made from a rendered rectified pair, with their exact calibration.

The raw left camera is the rendered left camera turned by ``RL`` (``X_rendered = RL X_raw``),
with intrinsics ``K1`` and distortion ``D1``; the raw right camera is the rendered right one
turned by ``RR``, with ``K2``, ``D2``. A raw image is the rendered one resampled where each raw
pixel's ray meets it (``cv2.initInverseRectificationMap``), and the stereo calibration is
``R = RR^T RL``, ``T = -RR^T (b, 0, 0)``: ``X_right = R X_left + T`` as ``cv2.stereoCalibrate``
gives it. The raw left camera's pose is the rendered one's times ``RL``.
"""
from __future__ import annotations

import cv2
import numpy as np

RL = cv2.Rodrigues(np.array([0.012, 0.02, -0.015]))[0]
RR = cv2.Rodrigues(np.array([-0.01, 0.016, 0.011]))[0]
DIST1 = np.array([-0.16, 0.035, 0.0012, -0.0009, 0.0])
DIST2 = np.array([-0.12, 0.02, -0.0008, 0.0011, 0.0])


def intrinsics(f: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


class RawPair:
    """The raw cameras of a rendered rectified camera ``(f, cx, cy, baseline)`` of images ``size = (W, H)``."""

    def __init__(self, f: float, cx: float, cy: float, baseline: float, size: tuple[int, int]):
        w, h = size
        self.size, self.baseline = size, baseline
        self.kr = intrinsics(f, cx, cy)
        self.k1 = intrinsics(0.97 * f, cx + 0.01 * w, cy - 0.008 * h)
        self.k2 = intrinsics(0.985 * f, cx - 0.012 * w, cy + 0.01 * h)
        self.rotation = RR.T @ RL
        self.translation = -RR.T @ np.array([baseline, 0.0, 0.0])
        self._maps = [cv2.initInverseRectificationMap(k, d, r, self.kr, size, cv2.CV_32FC1)
                      for k, d, r in ((self.k1, DIST1, RL), (self.k2, DIST2, RR))]

    def calib_yaml(self, q_cw: np.ndarray) -> dict:
        """The ``calib.yaml`` mapping: the raw calibration and the raw left camera's pose, ``q_cw``
        being the rendered left camera's."""
        q_raw = np.array(q_cw, dtype=np.float64).copy()
        q_raw[:3, :3] = q_raw[:3, :3] @ RL
        return {"K1": self.k1.tolist(), "D1": DIST1.tolist(), "K2": self.k2.tolist(), "D2": DIST2.tolist(),
                "R": self.rotation.tolist(), "T": self.translation.tolist(), "image_size": list(self.size),
                "Q_cw": q_raw.tolist()}

    def distort(self, image: np.ndarray, side: int, nearest: bool = False) -> np.ndarray:
        """The raw camera ``side`` (0 left, 1 right)'s view of a rendered image (0 where it sees
        beyond the rendered image)."""
        mx, my = self._maps[side]
        flags = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
        return cv2.remap(image, mx, my, flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def to_rendered(self, side: int, r_rect: np.ndarray, p_rect: np.ndarray) -> np.ndarray:
        """The homography from a rectified image (rotation ``r_rect`` from the raw camera, projection
        ``p_rect``) to the rendered one: ``K_r R_side r_rect^T K_p^-1``."""
        turn = RL if side == 0 else RR
        return self.kr @ turn @ r_rect.T @ np.linalg.inv(p_rect[:, :3])

    def raw_to_rendered(self, side: int, xy: np.ndarray) -> np.ndarray:
        """Rendered-image positions ``(N, 2)`` of raw pixel positions ``xy (N, 2)`` (the inverse maps, bilinear)."""
        mx, my = self._maps[side]
        x = cv2.remap(mx, xy[:, 0].astype(np.float32)[None], xy[:, 1].astype(np.float32)[None], cv2.INTER_LINEAR)
        y = cv2.remap(my, xy[:, 0].astype(np.float32)[None], xy[:, 1].astype(np.float32)[None], cv2.INTER_LINEAR)
        return np.stack([x[0], y[0]], -1)
