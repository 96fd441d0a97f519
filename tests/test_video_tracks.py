"""Tracking from video: the same rendered scene as PNG folders, a side-by-side mp4 and two mp4 files.

mp4v (what opencv-python-headless writes) is lossy: 2.3-2.9 grey levels of mean absolute
difference on these renders, about the renderer's own sensor noise (2 levels). So the tracks
from video are not those of the PNG run; what the codec's loss explains is measured by a run on
the PNG frames with Gaussian noise of 3 grey levels added (a loss of the same size, but no
codec). One draw of that noise is one sample of how far such a loss moves the track, so the
slow test runs three draws and asks each video's track to stay within 1.3 times the largest of
them, which a pair whose frames are one off fails (measured on ``cross``: videos 1.7-2.1 cm RMS
from the PNG run, the three noise draws 1.6-1.8 cm, one frame off 4.2 cm; with a single draw,
1.6 cm on one run, the tolerance was below the videos'), and a pair with left and right
swapped does not start. That a video decodes to its own frames and to no neighbour is
checked frame by frame in ``tests/test_inputs.py``.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from torchtrack.cli.batch_track import main
from torchtrack.cli.outputs import read_tracks
from torchtrack.io import Frame, write_dataset
from torchtrack.synth.scenarios import load_scenario
from torchtrack.synth.sequence import calibration, init_box, iter_frames, to_dataset_frame


NOISE_DRAWS = 3   # draws of codec-sized noise: the spread of their tracks is the tolerance


def write_variants(root, scenario, kinds):
    """The scene as dataset folders, one per kind: ``png``, ``side_by_side``, ``pair``, ``top_bottom``,
    ``noisy``, ``noisy1``, ... (PNG + noise, one draw each), ``shifted`` (video one frame ahead),
    ``swapped`` (left and right exchanged)."""
    rendered = list(iter_frames(scenario))
    frames = [to_dataset_frame(f) for f in rendered]
    box = {scenario.target: init_box(rendered[0].mask, scenario.target)}
    calib = calibration(scenario)

    def noisy(seed):
        rng = np.random.default_rng(seed)

        def add(image):
            return np.clip(np.round(image + rng.normal(0.0, 3.0, image.shape)), 0, 255).astype(np.uint8)
        return [Frame(add(f.left), add(f.right), f.truth) for f in frames], "png"

    made = {"png": (frames, "png"), "side_by_side": (frames, "side_by_side"), "pair": (frames, "pair"),
            "top_bottom": (frames, "top_bottom"),
            **{f"noisy{i}" if i else "noisy": noisy(7 + i) for i in range(NOISE_DRAWS)},
            "shifted": (frames[1:] + frames[-1:], "side_by_side"),
            "swapped": ([Frame(f.right, f.left, f.truth) for f in frames], "side_by_side")}
    return {k: write_dataset(root / k, made[k][0], calib, init=box, meta={"fps": scenario.scene.fps},
                             frames_format=made[k][1]) for k in kinds}


def track(paths, out):
    main([*(str(p) for p in paths), "--out", str(out), "--quiet", "--batch-size", str(len(paths))])
    tracks = {}
    for p in paths:
        summary = json.loads((out / p.name / "summary.json").read_text())
        t = read_tracks(out / p.name / "tracks.csv")
        tracks[p.name] = (summary, t.reported(summary["targets"][0]["id"]) if summary["frames"]["rows"] else None)
    return tracks


def rms_apart(a, b) -> float:
    """RMS distance of the torso centres of two runs' reported tracks (``track``'s values)."""
    (_, (_, sa)), (_, (_, sb)) = a, b
    return float(np.sqrt((np.linalg.norm(sa[:, 3:6] - sb[:, 3:6], axis=1) ** 2).mean()))


def test_short_clip(tmp_path):
    """12 frames of ``demo``: the videos are read as videos and tracked; their tracks are as near the
    renderer's truth as the PNG run's (position RMSE at most 3 cm more); swapped images do not start."""
    scenario = load_scenario("demo", frames=12)
    paths = write_variants(tmp_path, scenario, ("png", "side_by_side", "pair", "swapped"))
    tracks = track(list(paths.values()), tmp_path / "out")
    truth = np.stack([scenario.scene.states(k)[scenario.target] for k in range(scenario.frames)])

    def rmse(kind):
        frames, states = tracks[kind][1]
        return float(np.sqrt((np.linalg.norm(states[:, 3:6] - truth[frames, 3:6], axis=1) ** 2).mean()))

    for kind in ("side_by_side", "pair"):
        summary = tracks[kind][0]
        assert summary["input"]["kind"] == "video" and summary["input"]["layout"] == kind
        assert summary["outcome"] == "tracked" and summary["frames"]["used"] == 12
        assert rmse(kind) <= rmse("png") + 0.03, (kind, rmse(kind), rmse("png"))
    assert tracks["swapped"][0]["outcome"] == "failed_to_start"


@pytest.mark.slow
def test_cross_as_video(tmp_path):
    """``cross`` (90 frames): each video's track within 1.3 times the largest distance that three draws
    of codec-sized noise put between the PNG run and a run of the noisy PNG frames; a video one frame
    off is not."""
    scenario = load_scenario("cross")
    noise = ("noisy",) + tuple(f"noisy{i}" for i in range(1, NOISE_DRAWS))
    kinds = ("png", "side_by_side", "pair", "top_bottom", *noise, "shifted", "swapped")
    paths = write_variants(tmp_path, scenario, kinds)
    tracks = track(list(paths.values()), tmp_path / "out")
    tolerance = 1.3 * max(rms_apart(tracks[k], tracks["png"]) for k in noise)
    print({k: round(100 * rms_apart(tracks[k], tracks["png"]), 2) for k in kinds if tracks[k][1]}, "cm")
    for kind in ("side_by_side", "pair", "top_bottom"):
        assert tracks[kind][0]["outcome"] == "tracked"
        assert rms_apart(tracks[kind], tracks["png"]) <= tolerance, (kind, rms_apart(tracks[kind], tracks["png"]))
    # The controls: what the check must catch.
    assert rms_apart(tracks["shifted"], tracks["png"]) > tolerance
    assert tracks["swapped"][0]["outcome"] == "failed_to_start"
