"""A user's own recording as input: video files, JPEG frames, frame ranges, camera roll and unrectified cameras.

The oracles: the frames written (a video decodes to them within the codec's loss, and to no
other frame), OpenCV's own ``FileStorage`` for the calibration layout, and the known raw
cameras of a rendered pair for the rectification (the rectified frames are the rendered ones,
moved by the homography the known rotations and intrinsics give).
"""
from __future__ import annotations

import math
import pickle
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml

from torchtrack.io import BatchReader, Calibration, DatasetError, Frame, FrameTruth, read_dataset, write_dataset
from torchtrack.io.rectification import StereoCalibration

H, W = 64, 96
CALIB = Calibration.from_height_tilt(80.0, 47.5, 31.5, 0.1, height=1.2, tilt_rad=0.05)


def smooth_frames(n: int, *, shift: int = 3, disparity: int = 4, truth: bool = False, seed: int = 0) -> list[Frame]:
    """A smooth random texture moving ``shift`` px per frame to the right; the right image is the
    left one moved ``disparity`` px to the left (what a codec keeps well, and each frame distinct)."""
    rng = np.random.default_rng(seed)
    big = cv2.GaussianBlur(rng.uniform(0, 255, (H, W + shift * n + disparity + 8)), (0, 0), 2.0)
    big = cv2.normalize(big, None, 20, 235, cv2.NORM_MINMAX).astype(np.uint8)
    frames = []
    for t in range(n):
        x = shift * (n - t)
        left = np.ascontiguousarray(big[:, x + disparity:x + disparity + W])
        right = np.ascontiguousarray(big[:, x:x + W])
        ft = None
        if truth:
            ft = FrameTruth({1: np.arange(12, dtype=np.float64) + t}, np.zeros((H, W), np.uint16))
        frames.append(Frame(left, right, ft))
    return frames


def mean_diff(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a.astype(np.int32) - b.astype(np.int32)).mean())


# --------------------------------------------------------------------------- video


@pytest.fixture(scope="module")
def frames():
    return smooth_frames(8, truth=True)


@pytest.fixture(scope="module")
def videos(tmp_path_factory, frames):
    root = tmp_path_factory.mktemp("videos")
    return {fmt: write_dataset(root / fmt, frames, CALIB, init={1: (10, 5, 40, 60)}, frames_format=fmt)
            for fmt in ("png", "side_by_side", "top_bottom", "pair")}


class TestVideo:
    @pytest.mark.parametrize("fmt", ["side_by_side", "top_bottom", "pair"])
    def test_decodes_to_the_frames_written(self, videos, frames, fmt):
        seq = read_dataset(videos[fmt])
        assert seq.num_frames == len(frames) and seq.size == (W, H) and seq.source.kind == "video"
        for t, fr in enumerate(frames):
            left, right = seq.images(t)
            assert left.shape == (H, W) and left.dtype == np.uint8
            # mp4v at OpenCV's fixed bitrate loses 2.3-2.5 grey levels (mean absolute difference) on
            # these textures; a neighbouring frame or the other image differs by 25-31: a swapped pair
            # or a frame off by one is five times further than the codec's loss.
            own = max(mean_diff(left, fr.left), mean_diff(right, fr.right))
            assert own < 3.5, own
            assert mean_diff(left, fr.right) > 5 * own
            for other in (t - 1, t + 1):
                if 0 <= other < len(frames):
                    assert mean_diff(left, frames[other].left) > 5 * own

    def test_frames_read_in_any_order(self, videos):
        seq = read_dataset(videos["side_by_side"])
        ahead = [seq.images(t) for t in range(seq.num_frames)]
        for t in (5, 2, 7, 0, 3):
            left, right = seq.images(t)
            assert np.array_equal(left, ahead[t][0]) and np.array_equal(right, ahead[t][1])

    def test_pickles_and_reads_on(self, videos):
        seq = read_dataset(videos["pair"])
        first = seq.images(3)
        again = pickle.loads(pickle.dumps(seq))
        assert np.array_equal(again.images(3)[0], first[0])

    def test_batch_with_png_sequence(self, videos):
        seqs = [read_dataset(videos["png"]), read_dataset(videos["side_by_side"])]
        reader = BatchReader(seqs)
        for t in (0, 4):
            batch = reader.frame(t)
            for b, seq in enumerate(seqs):
                assert torch.equal(batch.left[b], torch.from_numpy(seq.images(t)[0]).float())

    def test_truth_init_and_fingerprint(self, videos, frames):
        seqs = {fmt: read_dataset(p) for fmt, p in videos.items()}
        for seq in seqs.values():
            assert seq.init == {1: (10.0, 5.0, 40.0, 60.0)}
            np.testing.assert_array_equal(seq.truth_states()[1][3], frames[3].truth.states[1])
        prints = {fmt: s.fingerprint() for fmt, s in seqs.items()}
        assert len({p["frames"] for p in prints.values()}) == 4
        assert len({p["calib"] for p in prints.values()}) == 1
        assert seqs["top_bottom"].describe()["input"]["layout"] == "top_bottom"
        assert seqs["pair"].describe()["input"]["files"] == ["left.mp4", "right.mp4"]

    def test_layout_from_the_option(self, videos, tmp_path):
        d = shutil.copytree(videos["top_bottom"], tmp_path / "tb")
        shutil.rmtree(d / "gt")   # its masks are of the top/bottom frames' size: another layout fails on them
        calib = yaml.safe_load((d / "calib.yaml").read_text())
        del calib["stereo_layout"]
        (d / "calib.yaml").write_text(yaml.safe_dump(calib))
        assert read_dataset(d).size == (W // 2, 2 * H)          # read side by side, the default
        tb = read_dataset(d, stereo_layout="top_bottom")
        assert tb.size == (W, H)
        assert np.array_equal(tb.images(2)[1], read_dataset(videos["top_bottom"]).images(2)[1])


def _append(path: Path, text: str) -> None:
    with open(path, "a") as fh:
        fh.write(text)


BROKEN = {
    # name: (the folder copied, how it is broken (folder, the other folders, frames, tmp), the message)
    "unreadable video": ("side_by_side", lambda d, v, fr, tmp: (d / "stereo.mp4").write_bytes(b"no video"),
                         r"stereo\.mp4: not a video OpenCV can read"),
    "left without right": ("pair", lambda d, v, fr, tmp: (d / "right.mp4").unlink(),
                           r"left\.mp4: no right\.\* video beside it"),
    "videos of different lengths": ("pair", lambda d, v, fr, tmp: shutil.copy(
        write_dataset(tmp / "short", fr[:5], CALIB, frames_format="pair") / "right.mp4", d / "right.mp4"),
        r"right\.mp4: 5 frames, but .*left\.mp4 has 8"),
    "images and video": ("png", lambda d, v, fr, tmp: shutil.copy(v["side_by_side"] / "stereo.mp4", d),
                         r"holds image folders .* and video files \(stereo\.mp4\)"),
    "layout with images": ("png", lambda d, v, fr, tmp: _append(d / "calib.yaml", "stereo_layout: top_bottom\n"),
                           r"calib\.yaml: stereo_layout applies to a single stereo\.\* video"),
    "layout with two videos": ("pair", lambda d, v, fr, tmp: _append(d / "calib.yaml", "stereo_layout: top_bottom\n"),
                               r"stereo_layout applies to a single stereo\.\* video, and this folder has left\.mp4"),
    "bad layout": ("side_by_side", lambda d, v, fr, tmp: _append(d / "calib.yaml", "stereo_layout: diagonal\n"),
                   r"stereo_layout must be one of \['side_by_side', 'top_bottom'\]"),
    "truth of another length": ("side_by_side", lambda d, v, fr, tmp: (d / "gt/mask/000007.png").unlink(),
                                r"gt/mask/000007\.png: missing \(stereo\.mp4 has frame 7\)"),
}


@pytest.mark.parametrize("case", list(BROKEN))
def test_broken_video_folder(videos, frames, tmp_path, case):
    fmt, breaker, message = BROKEN[case]
    d = shutil.copytree(videos[fmt], tmp_path / "broken")
    breaker(d, videos, frames, tmp_path)
    with pytest.raises(DatasetError, match=message):
        read_dataset(d)


def test_odd_width_side_by_side(tmp_path):
    # OpenCV's video writers round an odd width down; its FFmpeg reader takes one image as a video.
    d = tmp_path / "odd"
    d.mkdir()
    cv2.imwrite(str(d / "stereo.png"), np.zeros((40, 95), np.uint8))
    (d / "calib.yaml").write_text(yaml.safe_dump(CALIB.to_dict()))
    with pytest.raises(DatasetError, match=r"stereo\.png: frames are 95 px wide, an odd number"):
        read_dataset(d)


# --------------------------------------------------------------------------- JPEG frames


class TestJpeg:
    def test_round_trip_within_jpeg_loss(self, frames, tmp_path):
        seq = read_dataset(write_dataset(tmp_path / "j", frames, CALIB, frames_format="jpg"))
        assert seq.left_paths[0].name == "000000.jpg" and seq.size == (W, H)
        assert seq.describe()["input"]["format"] == "jpg"
        for t in (0, 5):
            left, _ = seq.images(t)
            assert mean_diff(left, frames[t].left) < 1.0

    @pytest.mark.parametrize("progressive", [False, True])
    def test_size_from_the_header(self, tmp_path, progressive):
        from torchtrack.io.images import _image_size
        image = np.random.default_rng(1).integers(0, 255, (37, 53, 3), dtype=np.uint8)
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_PROGRESSIVE, int(progressive)])
        path = tmp_path / "a.jpg"
        path.write_bytes(buf.tobytes())
        assert _image_size(path) == (53, 37)

    def test_corrupt_header_and_body(self, frames, tmp_path):
        d = write_dataset(tmp_path / "j", frames, CALIB, frames_format="jpg")
        data = (d / "left/000002.jpg").read_bytes()
        (d / "left/000002.jpg").write_bytes(data[:len(data) // 2])       # header intact, data cut
        with pytest.raises(DatasetError, match=r"left/000002\.jpg: unreadable or corrupt JPEG image"):
            read_dataset(d).images(2)
        (d / "right/000001.jpg").write_bytes(b"\xff\xd8\xff\xe0\x00")
        with pytest.raises(DatasetError, match=r"right/000001\.jpg: not a readable JPEG image"):
            read_dataset(d)

    def test_mixed_formats(self, frames, tmp_path):
        d = write_dataset(tmp_path / "j", frames, CALIB, frames_format="jpg")
        (d / "left/000003.jpg").unlink()
        cv2.imwrite(str(d / "left/000003.png"), frames[3].left)
        with pytest.raises(DatasetError, match=r"mixed file formats in left/"):
            read_dataset(d)


# --------------------------------------------------------------------------- frame ranges


class TestFrameRange:
    def test_select(self, videos, frames):
        full = read_dataset(videos["png"])
        part = full.select(2, 8, 3)
        assert part.num_frames == 2 and part.frame_range == (2, 8, 3)
        assert np.array_equal(part.images(1)[0], frames[5].left)
        assert part.left_paths == [full.left_paths[2], full.left_paths[5]]
        np.testing.assert_array_equal(part.truth_states()[1][1, :6], frames[5].truth.states[1][:6])
        np.testing.assert_array_equal(part.truth_states()[1][1, 6:], 3 * frames[5].truth.states[1][6:])
        assert part.frame_truth(1).flow is None
        again = part.select(1)
        assert again.frame_range == (5, 8, 3) and np.array_equal(again.images(0)[0], frames[5].left)

    def test_fingerprint(self, videos):
        full = read_dataset(videos["side_by_side"])
        assert full.select(0).fingerprint() == full.fingerprint()
        assert full.select(1).fingerprint()["frames"] != full.fingerprint()["frames"]
        assert full.select(1).fingerprint()["calib"] == full.fingerprint()["calib"]

    def test_empty_range(self, videos):
        with pytest.raises(DatasetError, match=r"frame range 9\.\.8 holds no frame \(the sequence has 8\)"):
            read_dataset(videos["png"]).select(9)


# --------------------------------------------------------------------------- camera roll, no pose


class TestPose:
    def test_roll_key(self, videos, tmp_path):
        d = shutil.copytree(videos["png"], tmp_path / "r")
        (d / "calib.yaml").write_text("f: 80\ncx: 47.5\ncy: 31.5\nbaseline: 0.1\ncamera_height: 1.4\n"
                                      "camera_tilt_deg: 12\ncamera_roll_deg: -4\n")
        calib = read_dataset(d).calib
        assert (round(calib.height, 12), round(calib.tilt_deg, 9), round(calib.roll_deg, 9)) == (1.4, 12.0, -4.0)
        from torchtrack.camera import Camera
        cam = Camera.create(80.0, 47.5, 31.5, 0.1, height=1.4, tilt=math.radians(12), roll=math.radians(-4),
                            dtype=torch.float64)
        np.testing.assert_allclose(calib.Q_cw, cam.Q_cw[0].numpy(), atol=1e-12)
        # The floor normal in the camera frame: roll turns it by -roll about the optical axis.
        down = -calib.Q_cw[1, :3]
        assert math.degrees(math.atan2(down[0], down[1])) == pytest.approx(-4.0)

    def test_roll_out_of_range(self, videos, tmp_path):
        d = shutil.copytree(videos["png"], tmp_path / "r")
        (d / "calib.yaml").write_text("f: 80\ncx: 47.5\ncy: 31.5\nbaseline: 0.1\ncamera_height: 1.4\n"
                                      "camera_roll_deg: 45\n")
        with pytest.raises(DatasetError, match=r"calib\.yaml: camera_roll_deg 45 is outside -30\.\.30 degrees"):
            read_dataset(d)

    def test_no_pose(self, videos, tmp_path):
        d = shutil.copytree(videos["png"], tmp_path / "n")
        (d / "calib.yaml").write_text("f: 80\ncx: 47.5\ncy: 31.5\nbaseline: 0.1\n")
        seq = read_dataset(d)
        assert not seq.calib.has_pose and seq.describe()["camera"]["floor"] is None
        with pytest.raises(DatasetError, match="pose over the floor is not known"):
            BatchReader([seq]).cameras
        assert seq.fingerprint()["calib"] != read_dataset(videos["png"]).fingerprint()["calib"]


# --------------------------------------------------------------------------- raw calibration


K1 = np.array([[84.0, 0.0, 49.0], [0.0, 83.0, 30.5], [0.0, 0.0, 1.0]])
K2 = np.array([[82.0, 0.0, 46.0], [0.0, 82.5, 33.0], [0.0, 0.0, 1.0]])
D1 = np.array([-0.21, 0.06, 0.0015, -0.001, 0.0])
D2 = np.array([-0.18, 0.04, -0.001, 0.0012, 0.0])
RAW = {"K1": K1, "D1": D1, "K2": K2, "D2": D2, "R": cv2.Rodrigues(np.array([0.01, -0.02, 0.015]))[0],
       "T": np.array([-0.1, 0.002, -0.001]), "image_size": [W, H]}


def raw_yaml(**change) -> dict:
    data = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in RAW.items()}
    data.update(change)
    return {k: v for k, v in data.items() if v is not None}


class TestRawCalibration:
    def test_filestorage_layout(self, videos, tmp_path):
        d = shutil.copytree(videos["png"], tmp_path / "fs")
        fs = cv2.FileStorage(str(d / "calib.yaml"), cv2.FILE_STORAGE_WRITE)
        for key, value in RAW.items():
            fs.write(key, np.asarray(value, dtype=np.int32 if key == "image_size" else np.float64))
        fs.write("E", np.eye(3))
        fs.write("camera_height", 1.3)
        fs.release()
        text = (d / "calib.yaml").read_text()
        assert "!!opencv" in text and text.startswith("%YAML")
        seq = read_dataset(d)
        plain = shutil.copytree(videos["png"], tmp_path / "plain")
        (plain / "calib.yaml").write_text(yaml.safe_dump({**raw_yaml(), "camera_height": 1.3}))
        other = read_dataset(plain)
        assert seq.calib == other.calib and seq.rectification is not None
        assert seq.fingerprint()["calib"] == other.fingerprint()["calib"]
        # FileStorage of OpenCV 4 starts with "%YAML:1.0", which is no YAML directive.
        (d / "calib.yaml").write_text(text.replace(text.splitlines()[0], "%YAML:1.0", 1))
        assert read_dataset(d).calib == other.calib

    def test_rectified_values(self):
        rect = StereoCalibration.from_dict(RAW).rectify()
        r1, r2, p1, p2, *_ = cv2.stereoRectify(K1, D1, K2, D2, (W, H), RAW["R"], RAW["T"].reshape(3, 1),
                                               flags=cv2.CALIB_ZERO_DISPARITY, alpha=0.0)
        assert (rect.f, rect.cx, rect.cy) == (p1[0, 0], p1[0, 2], p1[1, 2])
        assert rect.baseline == pytest.approx(-p2[0, 3] / p2[0, 0]) and rect.baseline == pytest.approx(
            np.linalg.norm(RAW["T"]), rel=1e-9)

    BAD = {
        "K not invertible": (dict(K1=[[0.0, 0, 49], [0, 83, 30], [0, 0, 1]]), r"K1 is not invertible: fx and fy"),
        "K last row": (dict(K2=[[82.0, 0, 46], [0, 82, 33], [0, 1, 1]]), r"K2 is not a camera matrix"),
        "K shape": (dict(K1=[[84.0, 0, 49], [0, 83, 30]]), r"K1 must be 3x3, got shape \(2, 3\)"),
        "R scaled": (dict(R=(2 * np.eye(3)).tolist()), r"R is not a rotation: R R\^T differs from the identity"),
        "R reflection": (dict(R=np.diag([1.0, 1.0, -1.0]).tolist()), r"R is not a rotation: its determinant is -1"),
        "T zero": (dict(T=[0.0, 0.0, 0.0]), r"T has zero length"),
        "T in millimetres": (dict(T=[-100.0, 0.0, 0.0]), r"T = \[-100.0, 0.0, 0.0\] is 100 long: .*millimetres"),
        "T vertical": (dict(T=[0.0, -0.1, 0.0]), r"T = \[0.0, -0.1, 0.0\]: the right camera is above or below the left one"),
        "T swapped": (dict(T=[0.1, 0.0, 0.0]), r"T = \[0.1, 0.0, 0.0\]: the right camera is to the left of the left one .*swapped"),
        "D count": (dict(D1=[0.1, 0.2, 0.3]), r"D1 must hold 4, 5, 8, 12 or 14 distortion coefficients"),
        "image size": (dict(image_size=[2 * W, 2 * H]), r"image_size 192x128 does not match the frames \(96x64\)"),
        "missing key": (dict(D2=None), r"missing key\(s\) \['D2'\] of the raw stereo calibration"),
        "both forms": (dict(f=80.0), r"give either the rectified f, cx, cy, baseline or the raw"),
        "unknown key": (dict(P1=np.eye(3).tolist()), r"unknown key\(s\) \['P1'\]"),
    }

    @pytest.mark.parametrize("case", list(BAD))
    def test_bad(self, videos, tmp_path, case):
        change, message = self.BAD[case]
        d = shutil.copytree(videos["png"], tmp_path / "bad")
        (d / "calib.yaml").write_text(yaml.safe_dump(raw_yaml(**change)))
        with pytest.raises(DatasetError, match=re.escape(str(d / "calib.yaml")) + ": " + message):
            read_dataset(d)


def test_evaluate_a_run_of_a_frame_range(tmp_path):
    """``evaluate`` opens the dataset with the range a result was tracked with (``summary.json``'s
    ``input``), so it compares the tracks with the truth of those frames."""
    from torchtrack.cli import batch_track as bt
    from torchtrack.cli import evaluate as ev
    data = tmp_path / "data"
    data.mkdir()
    shutil.copytree(bt.demo_dataset(tmp_path / "cache", size=(160, 120), frames=9, progress=False), data / "demo")
    out = tmp_path / "out"
    args = ["--quiet", "--set", "candidates.max_candidates=4"]
    assert bt.main([str(data), "--out", str(out), "--start", "1", "--step", "2", *args]) == 0
    summary = yaml.safe_load((out / "demo/summary.json").read_text())
    assert summary["input"]["start"] == 1 and summary["input"]["step"] == 2 and summary["frames"]["total"] == 4
    assert ev.main([str(out), "--data", str(data), "--json", str(tmp_path / "e.json"), "--quiet"]) == 0
    figures = yaml.safe_load((tmp_path / "e.json").read_text())["sequences"]["demo"]
    # Recomputed here: frame t of the results is the folder's frame 1 + 2 t.
    from torchtrack.cli.outputs import read_tracks
    frames, states = read_tracks(out / "demo/tracks.csv").reported(1)
    truth = read_dataset(data / "demo").truth_states()[1][1 + 2 * frames]
    rmse = float(np.sqrt((np.linalg.norm(states[:, 3:6] - truth[:, 3:6], axis=1) ** 2).mean()))
    assert figures["frames"] == 3 and figures["rmse_m"] == pytest.approx(rmse, rel=1e-6)
