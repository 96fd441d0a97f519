"""The README's "Your own stereo camera": a side-by-side video of two unrectified cameras, their
calibration as ``cv2.FileStorage`` writes it (``K1 D1 K2 D2 R T image_size``, no camera pose), no
``init.yaml``; one ``torchtrack`` command gives tracks, an overlay video and a top view.

The oracle is the renderer: the raw cameras are the known ones of ``tests/raw_cameras.py`` that
see the rendered rectified pair, so the person's true states are the scenario's. The floor
(height, tilt) is estimated by the tool and must come out as the scenario's camera.
"""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from raw_cameras import RL, RawPair
from torchtrack.cli.batch_track import EXIT_OK, main
from torchtrack.cli.outputs import read_tracks
from torchtrack.io import Calibration, Frame, read_dataset, write_dataset
from torchtrack.synth.scenarios import load_scenario
from torchtrack.synth.sequence import calibration, iter_frames

FRAMES = 12


def u8(image) -> np.ndarray:
    return image.round().clamp(0, 255).to(torch.uint8).cpu().numpy()


def write_calib(path, raw: RawPair) -> None:
    """What a user has from ``cv2.stereoCalibrate``: the raw calibration alone, in OpenCV's layout."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for key, value in (("K1", raw.k1), ("D1", None), ("K2", raw.k2), ("D2", None), ("R", raw.rotation),
                       ("T", raw.translation.reshape(3, 1)), ("image_size", np.array(raw.size, np.int32))):
        if value is None:
            value = raw.calib_yaml(np.eye(4))[key]
        fs.write(key, np.asarray(value, dtype=np.int32 if key == "image_size" else np.float64))
    fs.release()


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("own_camera")
    scenario = load_scenario("approach", frames=FRAMES)
    s = scenario.scene
    raw = RawPair(s.f, s.cx, s.cy, s.baseline, (s.width, s.height))
    frames = [Frame(raw.distort(u8(f.left), 0), raw.distort(u8(f.right), 1)) for f in iter_frames(scenario)]
    # the pose in the writer's calib.yaml is replaced by the raw calibration alone below
    seq = write_dataset(root / "recordings" / "walk", frames, calibration(scenario), frames_format="side_by_side")
    write_calib(seq / "calib.yaml", raw)
    out = root / "results"
    rc = main([str(root / "recordings"), "--out", str(out), "--overlay", "--topview", "--quiet"])
    return rc, scenario, seq, out / "walk"


def test_the_three_commands_give_tracks_video_and_top_view(run):
    rc, _, seq, out = run
    assert rc == EXIT_OK
    assert sorted(p.name for p in seq.iterdir()) == ["calib.yaml", "stereo.mp4"]   # video + calibration only
    assert cv2.FileStorage(str(seq / "calib.yaml"), cv2.FILE_STORAGE_READ).getNode("camera_height").empty()
    for name in ("tracks.csv", "summary.json", "overlay.mp4", "topview.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    video = cv2.VideoCapture(str(out / "overlay.mp4"))
    n = int(video.get(cv2.CAP_PROP_FRAME_COUNT))
    video.release()
    assert n == FRAMES - 1   # one overlay per tracked frame (1 .. T-1)


def test_summary_says_how_the_camera_and_the_target_came_about(run):
    _, scenario, seq, out = run
    s = json.loads((out / "summary.json").read_text())
    assert s["input"]["kind"] == "video" and s["input"]["layout"] == "side_by_side"
    cam = s["camera"]
    assert cam["calibration"] == "raw" and cam["rectification"] is not None and cam["floor"] == "estimated"
    # The floor estimate is the rectified left camera's pose (docs/method.md section 17: 2 cm and
    # 0.3 deg on such scenes). That camera sits where the rendered one does, turned by
    # RL R1^T (a ray d of the rectified camera is RL R1^T d in the rendered one's frame).
    rendered = calibration(scenario).Q_cw
    q = rendered.copy()
    q[:3, :3] = rendered[:3, :3] @ RL @ read_dataset(seq).rectification.R1.T
    want = Calibration(cam["f"], cam["cx"], cam["cy"], cam["baseline"], Q_cw=q)
    # Through mp4v the estimate is biased: 3.8 cm high and 0.7 deg more tilt here, where the same
    # raw frames as PNG give 0.3 cm and 0.15 deg (the codec's error on the floor, frozen over a static
    # scene's frames, so not averaged out; as two mp4v files 0.5 cm;
    # docs/notes/2026-12-17-own-camera.md). A wrong rectification or a swapped pair is metres off.
    # The codec's error is one draw (another encoder build may draw another): 6 cm and 1.2 deg.
    assert cam["height_m"] == pytest.approx(scenario.scene.camera_height, abs=0.06)
    assert cam["tilt_deg"] == pytest.approx(want.tilt_deg, abs=1.2)
    assert cam["roll_deg"] == pytest.approx(want.roll_deg, abs=0.5)
    assert cam["baseline"] == pytest.approx(scenario.scene.baseline, rel=1e-6)
    assert s["targets"] and all(t["init"] in ("motion", "detect") and t["status"] == "tracked"
                                for t in s["targets"])


def test_the_track_follows_the_person(run):
    """The reported torso centre of the person's target against the renderer's truth: within 15 cm RMS over the 11 frames
    (the same clip from the rendered PNG pair with the true camera is ~5 cm; the video's loss, the
    rectification's interpolation and the estimated floor add a few cm, docs/notes/2026-12-17-user-recordings.md).
    A person tracked on the wrong side, or a track that stays where it started while the person
    walks 0.5 m nearer, is further off than that."""
    _, scenario, _, out = run
    tracks = read_tracks(out / "tracks.csv")
    rmse = {}
    for tid in tracks.targets:   # the person, and any prop that detection took for one (the notes' 9 %)
        frames, states = tracks.reported(tid)
        truth = np.stack([scenario.scene.states(int(k))[scenario.target] for k in frames])
        rmse[tid] = float(np.sqrt((np.linalg.norm(states[:, 3:6] - truth[:, 3:6], axis=1) ** 2).mean()))
    assert min(rmse.values()) < 0.15, rmse
    walked = np.linalg.norm(truth[-1, 3:6] - truth[0, 3:6])
    assert walked > 0.3   # the check above would catch a track that stood still
