"""Pictures of tracking results like the paper's figures.

- :func:`overlay_frame`: a frame with each target's region ``S_t`` tinted, the
  model's outline at the estimate, the shoulder line, the vertex and the body
  origin (Fig. 9); :func:`write_video` turns such frames into a video.
- :func:`top_view`: the trajectory on the floor seen from above with the
  shoulder direction every few frames, and the ground truth when given (Fig. 12).
- :func:`criterion_plot`: the criterion (15) of every candidate over the frames,
  the reported one marked (Fig. 7).

Matplotlib is used through :class:`matplotlib.figure.Figure` only (no pyplot, no
display needed). The core pipeline never imports this module.

Example:
    >>> import numpy as np, torch
    >>> from torchtrack.camera import Camera
    >>> from torchtrack.config import ModelConfig
    >>> cam = Camera.create(f=60.0, cx=31.5, cy=23.5, baseline=0.1, height=1.2, tilt=0.0)
    >>> pose = torch.tensor([[0.0, 0.0, 0.0, 0.0, 1.2, 3.0]])
    >>> img = overlay_frame(np.zeros((48, 64), np.uint8), cam, pose, np.zeros((1, 48, 64), bool),
    ...                     ModelConfig(), scale=2)
    >>> img.shape, img.dtype
    ((96, 128, 3), dtype('uint8'))
"""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Mapping, Sequence

import cv2
import numpy as np
import torch
from matplotlib.figure import Figure

from torchtrack.camera import Camera
from torchtrack.config import ModelConfig
from torchtrack.person import body_origin_image, render_person, scaled_model, shoulder, vertex_image
from torchtrack.rigid import rotation_matrix

__all__ = ["TARGET_COLOURS", "overlay_scale", "overlay_frame", "write_video", "top_view", "criterion_plot"]

# Distinct colours (RGB, 0..255) for targets, in order.
TARGET_COLOURS = ((230, 60, 40), (40, 120, 230), (40, 180, 70), (230, 170, 30), (170, 60, 200),
                  (30, 190, 190), (230, 90, 160), (120, 120, 120))


def _colour(i: int) -> tuple[int, int, int]:
    return TARGET_COLOURS[i % len(TARGET_COLOURS)]


def overlay_scale(size: tuple[int, int], min_side: int = 480) -> int:
    """Integer up-scaling so the longer side of a ``(W, H)`` image is at least ``min_side``."""
    return max(1, -(-min_side // max(size)))


def overlay_frame(image: np.ndarray, cam: Camera, poses: torch.Tensor, regions: np.ndarray,
                  model: ModelConfig, *, labels: Sequence[str] | None = None, scale: int = 1,
                  title: str | None = None, sizes: Sequence[float] | None = None) -> np.ndarray:
    """One frame with the estimates of ``N`` targets drawn on it (Fig. 9).

    Args:
        image: ``(H, W)`` uint8 grey left image.
        cam: the sequence's camera, a batch of one.
        poses: ``(N, 6)`` or ``(N, 12)`` estimated states (the reported candidates).
        regions: ``(N, H, W)`` bool regions ``S_t``.
        model: the person model (``cfg.model``).
        labels: optional text per target, written at the vertex.
        scale: integer up-scaling of the picture (lines stay thin).
        title: optional text in the top-left corner.
        sizes: optional ``(N,)`` each target's size over the model's (``Tracker.scale``); the
            outline is drawn with the model scaled by it.

    Returns:
        ``(H * scale, W * scale, 3)`` uint8 RGB picture.
    """
    H, W = image.shape
    N = poses.shape[0]
    rgb = np.repeat(image[..., None], 3, -1).astype(np.float32)
    for i in range(N):
        tint = np.array(_colour(i), np.float32)
        m = regions[i]
        rgb[m] = 0.55 * rgb[m] + 0.45 * tint
    out = cv2.resize(rgb.clip(0, 255).astype(np.uint8), (W * scale, H * scale), interpolation=cv2.INTER_NEAREST)
    if N == 0:
        return out
    q = poses[None, :, :6].to(cam.f.dtype).to(cam.f.device)
    sizes = [1.0] * N if sizes is None else [float(v) for v in sizes]
    hit, vert, s_left, s_right, s_row = [], [], [], [], []
    with torch.no_grad():
        for i in range(N):   # one model size per target
            m_i, q_i = scaled_model(model, sizes[i]), q[:, i:i + 1]
            hit.append(render_person(cam, q_i, m_i, H, W).hit[0, 0].cpu().numpy())
            sh = shoulder(cam, q_i, m_i)
            vert.append(vertex_image(cam, q_i, m_i).uv[0, 0].cpu().numpy())
            s_left.append(float(sh.left[0, 0]))
            s_right.append(float(sh.right[0, 0]))
            s_row.append(float(sh.row[0, 0]))
        origin = body_origin_image(cam, q)[0][0].cpu().numpy()
    s = float(scale)
    # Pixel centres are at integer coordinates: (u, v) -> ((u + 0.5) s, (v + 0.5) s).
    px = lambda u, v: (int(round((u + 0.5) * s)), int(round((v + 0.5) * s)))  # noqa: E731
    for i in range(N):
        colour = _colour(i)
        up = cv2.resize(hit[i].astype(np.uint8), (W * scale, H * scale), interpolation=cv2.INTER_NEAREST)
        contours, _ = cv2.findContours(up, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, contours, -1, (255, 255, 255), 1, cv2.LINE_AA)
        if not np.isfinite([s_left[i], s_right[i], s_row[i], *vert[i], *origin[i]]).all():
            continue
        cv2.line(out, px(s_left[i], s_row[i]), px(s_right[i], s_row[i]), colour, max(1, scale // 2), cv2.LINE_AA)
        cv2.line(out, px(s_left[i], s_row[i]), px(s_right[i], s_row[i]), (255, 255, 0), 1, cv2.LINE_AA)
        cv2.circle(out, px(*vert[i]), max(2, scale + 1), (255, 255, 0), -1, cv2.LINE_AA)
        cv2.drawMarker(out, px(*origin[i]), (255, 255, 0), cv2.MARKER_CROSS, max(6, 4 * scale), 1, cv2.LINE_AA)
        if labels is not None:
            org = px(vert[i][0] + 2, vert[i][1] - 2)
            cv2.putText(out, labels[i], org, cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)
    if title:
        cv2.putText(out, title, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def write_video(frames: Sequence[Path], path: Path, fps: float = 10.0) -> Path | None:
    """Encode PNG ``frames`` into ``path.mp4`` (MPEG-4 part 2) or, where that codec is missing,
    ``path.avi`` (Motion-JPEG). Returns the file written, or ``None`` with a warning."""
    if not frames:
        return None
    first = cv2.imread(str(frames[0]))
    h, w = first.shape[:2]
    for suffix, codec in ((".mp4", "mp4v"), (".avi", "MJPG")):
        target = path.with_suffix(suffix)
        writer = cv2.VideoWriter(str(target), cv2.VideoWriter_fourcc(*codec), float(fps), (w, h))
        if not writer.isOpened():
            writer.release()
            target.unlink(missing_ok=True)
            continue
        for f in frames:
            writer.write(cv2.imread(str(f)))
        writer.release()
        if target.exists() and target.stat().st_size > 0:
            return target
        target.unlink(missing_ok=True)
    warnings.warn(f"no video codec available in this OpenCV build; the overlay stays as PNG frames "
                  f"next to {path}", RuntimeWarning, stacklevel=2)
    return None


def _floor_axes(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World shoulder (X_b) and chest (Z_b) directions ``(T, 3)`` of ``(T, 12)`` states."""
    rot = rotation_matrix(torch.as_tensor(states[:, :3], dtype=torch.float64)).numpy()
    return rot[..., 0], rot[..., 2]


def _draw_track(ax, states: np.ndarray, model: ModelConfig, colour, label: str, every: int,
                style: str = "-", alpha: float = 1.0) -> None:
    ok = np.isfinite(states).all(-1)
    st = states[ok]
    if len(st) == 0:
        return
    ax.plot(st[:, 3], st[:, 5], style, color=colour, lw=1.5, alpha=alpha, label=label)
    half = model.torso_w / 2 + model.r
    xb, zb = _floor_axes(st)
    for j in list(range(0, len(st), every)) + [len(st) - 1]:
        cx, cz = st[j, 3], st[j, 5]
        ax.plot([cx - half * xb[j, 0], cx + half * xb[j, 0]], [cz - half * xb[j, 2], cz + half * xb[j, 2]],
                style, color=colour, lw=2.5, alpha=alpha, solid_capstyle="round")
        ax.plot([cx, cx + 0.6 * half * zb[j, 0]], [cz, cz + 0.6 * half * zb[j, 2]], style, color=colour,
                lw=1, alpha=alpha)


def top_view(path: Path, tracks: Mapping[int, np.ndarray], model: ModelConfig, *,
             truth: Mapping[int, np.ndarray] | None = None, camera_xz: tuple[float, float] = (0.0, 0.0),
             every: int = 5, title: str = "") -> Path:
    """The trajectories seen from above (Fig. 12): world X across, Z (away from the camera) up.

    Args:
        path: PNG to write.
        tracks: target -> ``(T, 12)`` reported states (NaN rows are skipped).
        model: the person model (the shoulder segment is ``torso_w + 2 r`` long).
        truth: optional target -> ``(T, 12)`` ground-truth states, drawn dashed.
        camera_xz: where the camera stands on the floor.
        every: a shoulder segment (with a tick towards the chest) every ``every`` frames.
        title: figure title.
    """
    fig = Figure(figsize=(6, 6), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    for i, (target, states) in enumerate(tracks.items()):
        colour = np.array(_colour(i)) / 255
        if truth is not None and target in truth:
            _draw_track(ax, truth[target], model, colour, f"target {target} truth", every, "--", 0.45)
        _draw_track(ax, states, model, colour, f"target {target} estimate", every)
    ax.plot([camera_xz[0]], [camera_xz[1]], "k^", ms=9, label="camera")
    ax.set_xlabel("world X (m)")
    ax.set_ylabel("world Z (m, away from the camera)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or "top view: trajectory and shoulder direction")
    fig.tight_layout()
    fig.savefig(path)
    return path


def criterion_plot(path: Path, frames: np.ndarray, criterion: Mapping[int, np.ndarray],
                   alive: Mapping[int, np.ndarray], reported: Mapping[int, np.ndarray], *,
                   title: str = "") -> Path:
    """The criterion (15) of each candidate slot over the frames, one panel per target (Fig. 7).

    Args:
        path: PNG to write.
        frames: ``(T,)`` frame numbers.
        criterion, alive: target -> ``(T, K)`` per slot.
        reported: target -> ``(T,)`` reported slot.
        title: figure title.
    """
    n = max(1, len(criterion))
    fig = Figure(figsize=(7, 2.6 * n + 0.6), dpi=100)
    for row, target in enumerate(criterion):
        ax = fig.add_subplot(n, 1, row + 1)
        crit, live, rep = criterion[target], alive[target], reported[target]
        drawn = 0
        for k in range(crit.shape[1]):
            if not live[:, k].any():
                continue
            drawn += 1
            y = np.where(live[:, k], crit[:, k], np.nan)
            line, = ax.plot(frames, y, "-o", ms=2.5, lw=1.2, label=f"candidate {k}")
            mine = rep == k
            ax.plot(frames[mine], y[mine], "o", ms=6, mfc="none", color=line.get_color())
        ax.set_ylabel(f"target {target}\ncriterion (15)")
        ax.grid(True, alpha=0.3)
        if drawn:
            ax.legend(loc="upper right", fontsize=7, ncol=2)
        else:
            ax.text(0.5, 0.5, "no candidate alive", transform=ax.transAxes, ha="center", va="center")
    ax.set_xlabel("frame (circled: reported candidate)")
    fig.suptitle(title or "criterion of the candidates")
    fig.tight_layout()
    fig.savefig(path)
    return path
