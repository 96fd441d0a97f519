"""Dataset folders: round trips, atomic writes, batched reading and every malformed folder."""
from __future__ import annotations

import math
import os
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml

from torchtrack.camera import camera_to_world_from_height_tilt
from torchtrack.io import (
    BatchReader,
    Calibration,
    DatasetError,
    Frame,
    FrameTruth,
    find_datasets,
    group_by_size,
    read_dataset,
    read_flo,
    write_dataset,
    write_flo,
)

H, W = 24, 32


def make_frames(n: int, *, seed: int = 0, size=(H, W), truth: bool = True) -> list[Frame]:
    """Random-texture stereo frames with random (but well-formed) truth."""
    rng = np.random.default_rng(seed)
    h, w = size
    frames = []
    for t in range(n):
        left = rng.integers(0, 256, (h, w), dtype=np.uint8)
        right = rng.integers(0, 256, (h, w), dtype=np.uint8)
        ft = None
        if truth:
            mask = rng.integers(0, 3, (h, w)).astype(np.uint16)
            mask[0, 0] = 65535
            depth = rng.uniform(0.5, 20.0, (h, w)).astype(np.float32)
            depth[mask == 0] = np.inf
            disparity = rng.uniform(0.0, 300.0, (h, w)).astype(np.float32)
            flow = valid = None
            if t > 0:
                flow = rng.normal(0, 3, (h, w, 2)).astype(np.float32)
                valid = rng.random((h, w)) > 0.3
            states = {1: rng.normal(size=12), 2: rng.normal(size=12) * 1e-7}
            if t == 1:
                del states[2]  # person 2 out of view on frame 1
            ft = FrameTruth(states, mask, depth, disparity, flow, valid)
        frames.append(Frame(left, right, ft))
    return frames


CALIB = Calibration.from_height_tilt(40.0, 15.5, 11.5, 0.12, height=1.3, tilt_rad=0.1)


@pytest.fixture
def good(tmp_path) -> Path:
    """A valid 4-frame folder with init and truth, to be broken by each case."""
    return write_dataset(tmp_path / "seq", make_frames(4), CALIB, init={1: (2, 3, 20, 22)},
                         meta={"scenario": "test", "seed": 0})


# --------------------------------------------------------------------------- calibration


class TestCalibration:
    def test_height_tilt_matches_camera(self):
        q = camera_to_world_from_height_tilt(1.3, 0.1, dtype=torch.float64).numpy()
        np.testing.assert_allclose(CALIB.Q_cw, q, rtol=0, atol=1e-15)
        assert CALIB.Q_cw.dtype == np.float64

    def test_to_camera(self):
        cam = CALIB.to_camera(dtype=torch.float64)
        assert cam.f.shape == (1,) and cam.Q_cw.shape == (1, 4, 4)
        assert float(cam.f[0]) == 40.0 and float(cam.baseline[0]) == 0.12
        torch.testing.assert_close(cam.Q_cw[0], torch.tensor(CALIB.Q_cw))
        assert CALIB.to_camera().f.dtype == torch.float32

    def test_frozen(self):
        with pytest.raises(Exception):
            CALIB.f = 1.0
        with pytest.raises(ValueError):
            CALIB.Q_cw[0, 0] = 2.0

    @pytest.mark.parametrize("key,value", [("f", 0.0), ("f", -3.0), ("f", math.inf), ("f", math.nan),
                                           ("baseline", 0.0), ("baseline", math.inf),
                                           ("cx", math.nan)])
    def test_bad_values(self, key, value):
        args = dict(f=40.0, cx=15.5, cy=11.5, baseline=0.1, Q_cw=np.eye(4))
        args[key] = value
        with pytest.raises(DatasetError, match=key):
            Calibration(**args)

    def test_bad_q(self):
        with pytest.raises(DatasetError, match="4x4"):
            Calibration(40.0, 1.0, 1.0, 0.1, np.eye(3))
        with pytest.raises(DatasetError, match="orthonormal"):
            Calibration(40.0, 1.0, 1.0, 0.1, np.diag([2.0, 1.0, 1.0, 1.0]))
        q = np.eye(4)
        q[3, 0] = 1.0
        with pytest.raises(DatasetError, match="last row"):
            Calibration(40.0, 1.0, 1.0, 0.1, q)

    def test_height_tilt_form_in_yaml(self, good):
        (good / "calib.yaml").write_text(
            "f: 40\ncx: 15.5\ncy: 11.5\nbaseline: 0.12\ncamera_height: 1.3\ncamera_tilt_deg: 10\n")
        calib = read_dataset(good).calib
        expected = Calibration.from_height_tilt(40.0, 15.5, 11.5, 0.12, 1.3, math.radians(10))
        assert calib == expected

    def test_q_form_round_trip(self, tmp_path):
        q = np.array([[0.0, 0.0, 1.0, 0.3], [1.0, 0.0, 0.0, 1.1],
                      [0.0, 1.0, 0.0, -2.0], [0.0, 0.0, 0.0, 1.0]])
        calib = Calibration(123.456789, 10.25, 11.75, 0.0987654321, q)
        seq = read_dataset(write_dataset(tmp_path / "s", make_frames(1, truth=False), calib))
        assert seq.calib == calib
        assert np.array_equal(seq.calib.Q_cw, q)


# --------------------------------------------------------------------------- round trip


class TestRoundTrip:
    def test_everything(self, tmp_path):
        frames = make_frames(5)
        meta = {"scenario": "cross", "seed": np.int64(7), "target": 1, "renderer": "test"}
        init = {1: (2, 3, 20, 22), 4: (0.5, 0.0, 32.0, 24.0)}
        path = write_dataset(tmp_path / "seq", frames, CALIB, init=init, meta=meta)
        seq = read_dataset(path)
        assert seq.path == path and seq.name == "seq"
        assert seq.num_frames == len(seq) == 5 and seq.size == (W, H)
        assert seq.calib == CALIB
        assert seq.init == {1: (2.0, 3.0, 20.0, 22.0), 4: (0.5, 0.0, 32.0, 24.0)}
        assert seq.meta == {"scenario": "cross", "seed": 7, "target": 1, "renderer": "test"}
        assert seq.has_truth
        for t, ref in enumerate(frames):
            got = seq.frame(t)
            assert got.left.dtype == np.uint8 and np.array_equal(got.left, ref.left)
            assert np.array_equal(got.right, ref.right)
            gt, rt = got.truth, ref.truth
            assert gt.mask.dtype == np.uint16 and np.array_equal(gt.mask, rt.mask)
            assert gt.depth.dtype == np.float32 and np.array_equal(gt.depth, rt.depth)
            assert np.isinf(gt.depth[rt.mask == 0]).all()
            assert np.array_equal(gt.disparity, rt.disparity)
            assert gt.states.keys() == rt.states.keys()
            for pid in rt.states:
                assert np.array_equal(gt.states[pid], rt.states[pid])
            if t == 0:
                assert gt.flow is None and gt.flow_valid is None
            else:
                assert np.array_equal(gt.flow_valid, rt.flow_valid)
                assert np.array_equal(gt.flow[rt.flow_valid], rt.flow[rt.flow_valid])
                assert (gt.flow[~rt.flow_valid] == 0).all()
        states = seq.truth_states()
        assert sorted(states) == [1, 2] and states[1].shape == (5, 12)
        assert np.isnan(states[2][1]).all()
        assert np.array_equal(states[2][3], frames[3].truth.states[2])
        assert seq.frame(2, truth=False).truth is None

    def test_without_truth(self, tmp_path):
        seq = read_dataset(write_dataset(tmp_path / "s", make_frames(2, truth=False), CALIB))
        assert not seq.has_truth and seq.frame(1).truth is None
        assert seq.init == {} and seq.meta == {}
        assert sorted(os.listdir(seq.path)) == ["calib.yaml", "left", "right"]

    def test_partial_truth_fields(self, tmp_path):
        frames = make_frames(3)
        for fr in frames:
            fr.truth.depth = fr.truth.flow = fr.truth.flow_valid = None
        seq = read_dataset(write_dataset(tmp_path / "s", frames, CALIB))
        truth = seq.frame(2).truth
        assert truth.depth is None and truth.flow is None and truth.disparity is not None
        assert not (seq.path / "gt" / "depth").exists()

    def test_colour_png_read_as_grey(self, good):
        rng = np.random.default_rng(3)
        bgr = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        cv2.imwrite(str(good / "left" / "000001.png"), bgr)
        got = read_dataset(good).frame(1).left
        assert got.shape == (H, W) and np.array_equal(got, cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))

    def test_kitti_disparity_png(self, good):
        shutil.rmtree(good / "gt" / "disparity")
        (good / "gt" / "disparity").mkdir()
        rng = np.random.default_rng(4)
        raw = rng.integers(0, 65536, (4, H, W)).astype(np.uint16)
        for t in range(4):
            cv2.imwrite(str(good / "gt" / "disparity" / f"{t:06d}.png"), raw[t])
        disp = read_dataset(good).frame(2).truth.disparity
        assert disp.dtype == np.float32 and np.array_equal(disp, raw[2] / np.float32(256))

    def test_flo(self, tmp_path):
        rng = np.random.default_rng(5)
        flow = rng.normal(size=(5, 7, 2)).astype(np.float32)
        valid = rng.random((5, 7)) > 0.5
        write_flo(tmp_path / "a.flo", flow, valid)
        data = (tmp_path / "a.flo").read_bytes()
        assert len(data) == 12 + 5 * 7 * 8
        assert np.frombuffer(data[:4], "<f4")[0] == 202021.25
        assert tuple(np.frombuffer(data[4:12], "<i4")) == (7, 5)
        raw = np.frombuffer(data[12:], "<f4").reshape(5, 7, 2)
        assert (raw[~valid] == np.float32(1e10)).all()
        got, got_valid = read_flo(tmp_path / "a.flo")
        assert np.array_equal(got_valid, valid) and np.array_equal(got[valid], flow[valid])

    def test_generator_and_progress(self, tmp_path):
        frames = make_frames(3, truth=False)
        path = write_dataset(tmp_path / "s", (f for f in frames), CALIB, progress=True)
        assert read_dataset(path).num_frames == 3


# --------------------------------------------------------------------------- atomic writes


class TestAtomicWrite:
    def test_failure_midway_leaves_nothing(self, tmp_path):
        frames = make_frames(5)

        def broken():
            yield from frames[:3]
            raise RuntimeError("renderer crashed")

        with pytest.raises(RuntimeError, match="renderer crashed"):
            write_dataset(tmp_path / "seq", broken(), CALIB)
        assert os.listdir(tmp_path) == []

    def test_bad_frame_midway_leaves_nothing(self, tmp_path):
        frames = make_frames(3, truth=False)
        frames[2] = Frame(frames[2].left[:10], frames[2].right[:10])
        with pytest.raises(DatasetError, match="frame 2"):
            write_dataset(tmp_path / "seq", frames, CALIB)
        assert os.listdir(tmp_path) == []

    def test_refuses_non_empty(self, good):
        (good.parent / "other").mkdir()
        (good.parent / "other" / "keep.txt").write_text("x")
        with pytest.raises(DatasetError, match=re.escape(str(good.parent / "other")) + ".*not empty"):
            write_dataset(good.parent / "other", make_frames(1, truth=False), CALIB)
        assert (good.parent / "other" / "keep.txt").read_text() == "x"

    def test_overwrite_and_empty_folder(self, good):
        frames = make_frames(2, seed=9, truth=False)
        write_dataset(good, frames, CALIB, overwrite=True)
        seq = read_dataset(good)
        assert seq.num_frames == 2 and not seq.has_truth
        assert sorted(os.listdir(good.parent)) == ["seq"]
        (good.parent / "empty").mkdir()
        assert read_dataset(write_dataset(good.parent / "empty", frames, CALIB)).num_frames == 2

    def test_truth_on_some_frames_only(self, tmp_path):
        frames = make_frames(3)
        frames[1].truth = None
        with pytest.raises(DatasetError, match="frame 1: truth is missing"):
            write_dataset(tmp_path / "s", frames, CALIB)
        assert os.listdir(tmp_path) == []

    def test_bad_init_on_write(self, tmp_path):
        with pytest.raises(DatasetError, match="outside"):
            write_dataset(tmp_path / "s", make_frames(1), CALIB, init={1: (0, 0, W + 1, 5)})
        assert os.listdir(tmp_path) == []


# --------------------------------------------------------------------------- batches


class TestBatchReader:
    @pytest.fixture
    def sequences(self, tmp_path):
        return [read_dataset(write_dataset(tmp_path / f"s{i}", make_frames(n, seed=i, truth=False),
                                           Calibration.from_height_tilt(30.0 + i, 15.5, 11.5, 0.1,
                                                                        1.0 + i, 0.0)))
                for i, n in enumerate([3, 5, 1])]

    def test_lengths_validity_padding(self, sequences):
        reader = BatchReader(sequences)
        assert len(reader) == 5
        batches = list(reader)
        assert [b.t for b in batches] == list(range(5))
        valid = torch.stack([b.valid for b in batches])
        expected = torch.tensor([[t < n for n in (3, 5, 1)] for t in range(5)])
        assert torch.equal(valid, expected)
        for b in batches:
            assert b.left.shape == b.right.shape == (3, H, W)
            assert b.left.dtype == torch.float32 and b.valid.dtype == torch.bool
            assert (b.left[~b.valid] == 0).all() and (b.right[~b.valid] == 0).all()

    @pytest.mark.batch_invariance
    def test_batch_invariance(self, sequences):
        # uint8 images converted to float32: exact, no arithmetic.
        batches = list(BatchReader(sequences))
        for i, seq in enumerate(sequences):
            alone = list(BatchReader([seq]))
            assert len(alone) == seq.num_frames
            for t, single in enumerate(alone):
                assert torch.equal(batches[t].left[i], single.left[0])
                assert torch.equal(batches[t].right[i], single.right[0])
                frame = seq.frame(t)
                assert torch.equal(single.left[0], torch.from_numpy(frame.left).float())

    def test_cameras(self, sequences):
        cams = BatchReader(sequences).cameras
        assert cams.f.shape == (3,) and cams.Q_cw.shape == (3, 4, 4)
        assert cams.f.tolist() == [30.0, 31.0, 32.0]
        assert cams.Q_cw[:, 1, 3].tolist() == [1.0, 2.0, 3.0]

    def test_size_mismatch(self, sequences, tmp_path):
        big = read_dataset(write_dataset(tmp_path / "big", make_frames(2, size=(30, 40), truth=False),
                                         CALIB))
        with pytest.raises(DatasetError, match=r"big.* 40x30 .*s0.* 32x24"):
            BatchReader([sequences[0], big])
        groups = group_by_size([sequences[0], big, sequences[1]])
        assert [[s.name for s in g] for g in groups] == [["s0", "s1"], ["big"]]

    def test_corrupt_frame_midway(self, sequences):
        path = sequences[1].left_paths[3]
        path.write_bytes(path.read_bytes()[:60])
        reader = BatchReader(sequences)
        it = iter(reader)
        for _ in range(3):
            next(it)
        with pytest.raises(DatasetError, match=re.escape(str(path)) + ".*corrupt"):
            next(it)

    def test_corrupt_frame_stop(self, sequences):
        path = sequences[1].left_paths[3]
        path.write_bytes(path.read_bytes()[:60])
        reader = BatchReader(sequences, on_error="stop")
        valid = torch.stack([b.valid for b in reader])
        assert valid[:, 1].tolist() == [True, True, True, False, False]
        assert list(reader.failures) == [1] and str(path) in str(reader.failures[1])


# --------------------------------------------------------------------------- finding folders


class TestFindDatasets:
    def test_tree(self, tmp_path):
        frames = make_frames(1, truth=False)
        for name in ["b/x", "a", "b/y/z", ".hidden/q"]:
            write_dataset(tmp_path / "root" / name, frames, CALIB)
        found = find_datasets(tmp_path / "root")
        assert found == [tmp_path / "root" / n for n in ["a", "b/x", "b/y/z"]]
        assert find_datasets([str(tmp_path / "root" / "a"), tmp_path / "root"])[0] == tmp_path / "root" / "a"
        assert len(find_datasets([tmp_path / "root" / "a", tmp_path / "root"])) == 3

    def test_none_found(self, tmp_path):
        (tmp_path / "empty" / "sub").mkdir(parents=True)
        with pytest.raises(DatasetError, match=re.escape(str(tmp_path / "empty")) + ": no dataset"):
            find_datasets([tmp_path / "empty"])
        with pytest.raises(DatasetError, match="nowhere: does not exist"):
            find_datasets(tmp_path / "nowhere")


# --------------------------------------------------------------------------- bad folders


def _rm(p: Path) -> None:
    shutil.rmtree(p) if p.is_dir() else p.unlink()


def _write_png(p: Path, shape) -> None:
    cv2.imwrite(str(p), np.zeros(shape, np.uint8))


def _calib(**changes) -> str:
    data = {"f": 40.0, "cx": 15.5, "cy": 11.5, "baseline": 0.12, "camera_height": 1.3,
            "camera_tilt_deg": 5.0}
    data.update(changes)
    return yaml.safe_dump({k: v for k, v in data.items() if v is not None})


def _init(*targets) -> str:
    return yaml.safe_dump({"targets": [{"id": i, "box": b} for i, b in targets]})


BAD = {
    # name: (break the folder, regex the message must match)
    "no left": (lambda d: _rm(d / "left"), r"seq: not a dataset folder \(no left/"),
    "no right": (lambda d: _rm(d / "right"), r"seq: not a dataset folder \(no right/"),
    "missing right frame": (lambda d: _rm(d / "right/000002.png"),
                            r"right/000002\.png: missing \(left/000002\.png exists\)"),
    "extra right frame": (lambda d: shutil.copy(d / "right/000000.png", d / "right/000004.png"),
                          r"right/000004\.png: extra frame"),
    "numbering gap": (lambda d: (_rm(d / "left/000001.png"), _rm(d / "right/000001.png")),
                      r"left: numbering gap, missing 000001\.png"),
    "duplicate number": (lambda d: shutil.copy(d / "left/000001.png", d / "left/01.png"),
                         r"left/01\.png: frame 1 is also given by .*left/000001\.png"),
    "stray file": (lambda d: (d / "left/readme.txt").write_text("x"), r"left/readme\.txt: unexpected"),
    "left size differs": (lambda d: _write_png(d / "left/000002.png", (H, W + 2)),
                          r"left/000002\.png: size 34x24 differs from .*left/000000\.png \(32x24\)"),
    "right size differs": (lambda d: _write_png(d / "right/000003.png", (H + 1, W)),
                           r"right/000003\.png: size 32x25 differs from .*left/000000\.png"),
    "garbage image": (lambda d: (d / "right/000001.png").write_bytes(b"not an image at all"),
                      r"right/000001\.png: not a readable PNG"),
    "missing calib": (lambda d: _rm(d / "calib.yaml"), r"calib\.yaml: missing calibration"),
    "calib not yaml": (lambda d: (d / "calib.yaml").write_text("f: [1, 2"), r"calib\.yaml: not valid YAML"),
    "calib missing f": (lambda d: (d / "calib.yaml").write_text(_calib(f=None)),
                        r"calib\.yaml: missing key 'f'"),
    "calib tilt without height": (lambda d: (d / "calib.yaml").write_text(_calib(camera_height=None)),
                                  r"calib\.yaml: camera_tilt_deg given without camera_height"),
    "calib f zero": (lambda d: (d / "calib.yaml").write_text(_calib(f=0.0)),
                     r"calib\.yaml: f must be positive"),
    "calib f negative": (lambda d: (d / "calib.yaml").write_text(_calib(f=-40.0)),
                         r"calib\.yaml: f must be positive"),
    "calib f inf": (lambda d: (d / "calib.yaml").write_text(_calib(f=math.inf)),
                    r"calib\.yaml: f must be finite"),
    "calib f nan": (lambda d: (d / "calib.yaml").write_text(_calib(f=math.nan)),
                    r"calib\.yaml: f must be finite"),
    "calib f text": (lambda d: (d / "calib.yaml").write_text(_calib(f="big")),
                     r"calib\.yaml: 'f' must be a number"),
    "calib baseline zero": (lambda d: (d / "calib.yaml").write_text(_calib(baseline=0)),
                            r"calib\.yaml: baseline must be positive"),
    "calib baseline inf": (lambda d: (d / "calib.yaml").write_text(_calib(baseline=math.inf)),
                           r"calib\.yaml: baseline must be finite"),
    "calib unknown key": (lambda d: (d / "calib.yaml").write_text(_calib(fx=40.0)),
                          r"calib\.yaml: unknown key\(s\) \['fx'\]"),
    "calib both forms": (lambda d: (d / "calib.yaml").write_text(_calib(Q_cw=np.eye(4).tolist())),
                         r"calib\.yaml: give either Q_cw or camera_height"),
    "calib bad Q shape": (lambda d: (d / "calib.yaml").write_text(
        _calib(camera_height=None, camera_tilt_deg=None, Q_cw=np.eye(3).tolist())),
        r"calib\.yaml: Q_cw must be 4x4"),
    "calib Q not rigid": (lambda d: (d / "calib.yaml").write_text(
        _calib(camera_height=None, camera_tilt_deg=None, Q_cw=(2 * np.eye(4)).tolist())),
        r"calib\.yaml: the last row of Q_cw"),
    "calib Q not orthonormal": (lambda d: (d / "calib.yaml").write_text(
        _calib(camera_height=None, camera_tilt_deg=None, Q_cw=np.diag([1.0, 1.1, 1.0, 1.0]).tolist())),
        r"calib\.yaml: the rotation part of Q_cw is not orthonormal"),
    "init outside": (lambda d: (d / "init.yaml").write_text(_init((1, [10, 10, 40, 20]))),
                     r"init\.yaml: target 1: box \[10.0, 10.0, 40.0, 20.0\] is outside the 32x24"),
    "init negative": (lambda d: (d / "init.yaml").write_text(_init((1, [-1, 0, 5, 5]))),
                      r"init\.yaml: target 1: .* outside"),
    "init empty box": (lambda d: (d / "init.yaml").write_text(_init((2, [10, 10, 10, 20]))),
                       r"init\.yaml: target 2: box .* is empty"),
    "init no targets": (lambda d: (d / "init.yaml").write_text("targets: []\n"),
                        r"init\.yaml: 'targets' must be a non-empty list"),
    "init duplicate": (lambda d: (d / "init.yaml").write_text(_init((1, [0, 0, 5, 5]), (1, [5, 5, 9, 9]))),
                       r"init\.yaml: duplicate target ids"),
    "init short box": (lambda d: (d / "init.yaml").write_text(_init((1, [0, 0, 5]))),
                       r"init\.yaml: targets\[0\]\.box must be"),
    "init detect misspelt": (lambda d: (d / "init.yaml").write_text("init: detected\n"),
                             r"init\.yaml: 'init' takes the value 'detect' alone .*, got \{'init': 'detected'\}"),
    "init detect and targets": (lambda d: (d / "init.yaml").write_text("init: detect\n" + _init((1, [0, 0, 5, 5]))),
                                r"init\.yaml: 'init' takes the value 'detect' alone \(the persons found"),
    "init neither": (lambda d: (d / "init.yaml").write_text("boxes: []\n"),
                     r"init\.yaml: expected a mapping with a 'targets' list, or 'init: detect'"),
    "meta not mapping": (lambda d: (d / "meta.yaml").write_text("- a\n- b\n"),
                         r"meta\.yaml: expected a mapping"),
    "gt no states": (lambda d: _rm(d / "gt/states.csv"), r"gt/states\.csv: missing"),
    "gt no mask": (lambda d: _rm(d / "gt/mask"), r"gt/mask: missing"),
    "gt missing mask frame": (lambda d: _rm(d / "gt/mask/000003.png"), r"gt/mask/000003\.png: missing"),
    "gt missing flow frame": (lambda d: _rm(d / "gt/flow/000002.flo"), r"gt/flow/000002\.flo: missing"),
    "gt mask size": (lambda d: cv2.imwrite(str(d / "gt/mask/000001.png"), np.zeros((H, 5), np.uint16)),
                     r"gt/mask/000001\.png: size 5x24"),
    "gt states header": (lambda d: (d / "gt/states.csv").write_text("frame,person,x\n"),
                         r"gt/states\.csv: header must be"),
    "gt states frame": (lambda d: (d / "gt/states.csv").write_text(
        "frame,person,rx,ry,rz,tx,ty,tz,rx_dot,ry_dot,rz_dot,tx_dot,ty_dot,tz_dot\n9,1" + ",0" * 12 + "\n"),
        r"gt/states\.csv: line 2: frame 9 outside 0\.\.3"),
    "gt mixed disparity": (lambda d: cv2.imwrite(str(d / "gt/disparity/000009.png"),
                                                 np.zeros((H, W), np.uint16)),
                           r"gt/disparity/000009\.png: mixed file formats"),
    # Files that are not UTF-8 text: the file, the byte and its offset.
    "calib latin-1": (lambda d: (d / "calib.yaml").write_bytes("# café\n".encode("latin-1") + _calib().encode()),
                      r"calib\.yaml: not UTF-8 text \(byte 0xe9 at offset 5\)"),
    "calib binary": (lambda d: (d / "calib.yaml").write_bytes(bytes(range(256))),
                     r"calib\.yaml: not UTF-8 text \(byte 0x80 at offset 128\)"),
    "init latin-1": (lambda d: (d / "init.yaml").write_bytes(b"targets: [] # \xe9\n"),
                     r"init\.yaml: not UTF-8 text \(byte 0xe9 at offset 14\)"),
    "meta latin-1": (lambda d: (d / "meta.yaml").write_bytes(b"scenario: caf\xe9\n"),
                     r"meta\.yaml: not UTF-8 text \(byte 0xe9 at offset 13\)"),
    "gt states latin-1": (lambda d: (d / "gt/states.csv").write_bytes(b"frame,person\xe9\n"),
                          r"gt/states\.csv: not UTF-8 text \(byte 0xe9 at offset 12\)"),
    "gt states binary": (lambda d: (d / "gt/states.csv").write_bytes(b"\x00\x01\x02\xff"),
                         r"gt/states\.csv: not UTF-8 text \(byte 0xff at offset 3\)"),
    "calib is a folder": (lambda d: (_rm(d / "calib.yaml"), (d / "calib.yaml").mkdir()),
                          r"calib\.yaml: is a folder, expected a file"),
    "meta is a folder": (lambda d: (_rm(d / "meta.yaml"), (d / "meta.yaml").mkdir()), r"meta\.yaml: is a folder"),
    # Implausible calibration: the value named.
    "calib cx far off": (lambda d: (d / "calib.yaml").write_text(_calib(cx=1e6)),
                         r"calib\.yaml: cx 1000000\.0 is not inside or near the 32x24 image \(.*-16\.\.48\)"),
    "calib cy far off": (lambda d: (d / "calib.yaml").write_text(_calib(cy=-13.0)),
                         r"calib\.yaml: cy -13\.0 is not inside or near the 32x24 image \(.*-12\.\.36\)"),
    "calib height negative": (lambda d: (d / "calib.yaml").write_text(_calib(camera_height=-1.2)),
                              r"calib\.yaml: camera_height -1\.2 must be > 0"),
    "calib height zero": (lambda d: (d / "calib.yaml").write_text(_calib(camera_height=0)),
                          r"calib\.yaml: camera_height 0\.0 must be > 0"),
    "calib tilt 90": (lambda d: (d / "calib.yaml").write_text(_calib(camera_tilt_deg=90)),
                      r"calib\.yaml: camera_tilt_deg 90 is outside -60\.\.60 degrees"),
    "calib tilt -75": (lambda d: (d / "calib.yaml").write_text(_calib(camera_tilt_deg=-75.5)),
                       r"calib\.yaml: camera_tilt_deg -75\.5 is outside -60\.\.60 degrees"),
    "calib Q below the floor": (lambda d: (d / "calib.yaml").write_text(
        _calib(camera_height=None, camera_tilt_deg=None, Q_cw=_q(-1.0, 0.0))),
        r"calib\.yaml: Q_cw\[1\]\[3\] \(camera height\) -1\.0 must be > 0"),
    "calib Q looking down steeply": (lambda d: (d / "calib.yaml").write_text(
        _calib(camera_height=None, camera_tilt_deg=None, Q_cw=_q(1.2, 80.0))),
        r"calib\.yaml: the tilt of Q_cw's optical axis.* 80 is outside -60\.\.60"),
    # A link in left/ that points nowhere.
    "broken link": (lambda d: os.symlink(d / "nowhere.png", d / "left/000004.png"),
                    r"left/000004\.png: broken symbolic link \(to .*nowhere\.png, which does not exist\)"),
}


def _q(height: float, tilt_deg: float) -> list:
    return camera_to_world_from_height_tilt(height, math.radians(tilt_deg), dtype=torch.float64).tolist()


@pytest.mark.parametrize("case", list(BAD))
def test_bad_folder(good, case):
    breaker, message = BAD[case]
    breaker(good)
    with pytest.raises(DatasetError, match=message):
        read_dataset(good)


def test_unlistable_left_folder_names_it(good, monkeypatch):
    # As root the permission bits do not stop a read: the listing itself is made to fail.
    real = Path.iterdir

    def iterdir(self):
        if self == good / "left":
            raise PermissionError(13, "Permission denied", str(self))
        return real(self)

    monkeypatch.setattr(Path, "iterdir", iterdir)
    with pytest.raises(DatasetError, match=re.escape(str(good / "left")) + r": cannot list the folder "
                                           r"\(Permission denied\)"):
        read_dataset(good)


def test_e_notation_numbers_in_calib_and_init(good):
    (good / "calib.yaml").write_text("f: 4.0e1\ncx: 1.55E+1\ncy: 115e-1\nbaseline: 12e-2\n"
                                     "camera_height: 1.3\ncamera_tilt_deg: 5e0\n")
    (good / "init.yaml").write_text("targets:\n- id: 1\n  box: [2e0, 3, 2.0e1, 22]\n")
    seq = read_dataset(good)
    assert seq.calib == Calibration.from_height_tilt(40.0, 15.5, 11.5, 0.12, 1.3, math.radians(5.0))
    assert seq.init == {1: (2.0, 3.0, 20.0, 22.0)}


def test_init_detect(good):
    """``init: detect``: no boxes, the persons are to be found; the fingerprint tells it from no init.yaml."""
    (good / "init.yaml").unlink(missing_ok=True)
    without = read_dataset(good)
    (good / "init.yaml").write_text("init: detect\n")
    seq = read_dataset(good)
    assert (seq.init, seq.detect, without.detect) == ({}, True, False)
    assert seq.fingerprint()["init"] != without.fingerprint()["init"]
    assert seq.fingerprint()["frames"] == without.fingerprint()["frames"]


def test_8bit_mask_is_read_as_person_ids(good):
    ids = (np.arange(H * W).reshape(H, W) % 3).astype(np.uint8)
    cv2.imwrite(str(good / "gt/mask/000002.png"), ids)
    mask = read_dataset(good).frame_truth(2).mask
    assert mask.dtype == np.uint16 and np.array_equal(mask, ids)


def test_same_folder_given_twice_is_found_once(tmp_path, good):
    root = good.parent
    os.symlink(good, root / "link")
    again = [good, Path(str(good) + "/"), root / ".." / root.name / good.name, root / "link", root]
    assert find_datasets(again) == [good]


def test_fingerprint_follows_calibration_targets_and_frames(good, tmp_path):
    base = read_dataset(good).fingerprint()
    moved = tmp_path / "moved"
    shutil.copytree(good, moved)
    assert read_dataset(moved).fingerprint() == base
    (moved / "calib.yaml").write_text(_calib(baseline=0.2))
    changed = read_dataset(moved).fingerprint()
    assert changed["calib"] != base["calib"] and changed["all"] != base["all"]
    assert (changed["init"], changed["frames"]) == (base["init"], base["frames"])
    (moved / "init.yaml").write_text(_init((1, [2, 3, 20, 21])))
    assert read_dataset(moved).fingerprint()["init"] != base["init"]
    _write_png(moved / "left/000003.png", (H, W))  # another image (flat: another file size)
    assert read_dataset(moved).fingerprint()["frames"] != base["frames"]


class TestCorruptWhenRead:
    """Corruption past the header is found when the frame is read, with the file named."""

    @pytest.mark.parametrize("rel", ["left/000002.png", "right/000002.png", "gt/mask/000002.png"])
    def test_truncated_png(self, good, rel):
        path = good / rel
        path.write_bytes(path.read_bytes()[:40])
        seq = read_dataset(good)
        seq.frame(1)
        with pytest.raises(DatasetError, match=re.escape(str(path)) + ": unreadable or corrupt"):
            seq.frame(2)
        seq.frame(3)

    def test_bit_flip(self, good):
        path = good / "left/000001.png"
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0xFF
        path.write_bytes(bytes(data))
        with pytest.raises(DatasetError, match=re.escape(str(path))):
            read_dataset(good).frame(1)

    def test_corrupt_flo_and_npy(self, good):
        flo = good / "gt/flow/000002.flo"
        flo.write_bytes(flo.read_bytes()[:100])
        npy = good / "gt/depth/000003.npy"
        npy.write_bytes(npy.read_bytes()[:50])
        seq = read_dataset(good)
        with pytest.raises(DatasetError, match=re.escape(str(flo)) + ": corrupt .flo"):
            seq.frame(2)
        with pytest.raises(DatasetError, match=re.escape(str(npy)) + ": unreadable or corrupt"):
            seq.frame(3)

    def test_16bit_frame(self, good):
        path = good / "left/000001.png"
        cv2.imwrite(str(path), np.zeros((H, W), np.uint16))
        with pytest.raises(DatasetError, match=re.escape(str(path)) + ": image must be 8-bit"):
            read_dataset(good).frame(1)


def test_documented_examples_parse():
    """The YAML examples of docs/dataset.md are valid files of their kind."""
    text = (Path(__file__).resolve().parents[1] / "docs" / "dataset.md").read_text()
    blocks = [yaml.safe_load(b) for b in re.findall(r"```yaml\n(.*?)```", text, re.S)]
    calibs = [Calibration.from_dict(b) for b in blocks if "f" in b]
    assert len(calibs) == 2
    np.testing.assert_allclose(calibs[0].Q_cw, calibs[1].Q_cw, atol=1e-4)
    from torchtrack.io.folders import _check_init  # the same check init.yaml goes through
    (init,) = [b for b in blocks if "targets" in b]
    boxes = {t["id"]: t["box"] for t in init["targets"]}
    assert _check_init(boxes, (320, 240), "docs")[2] == (10.5, 60.0, 70.0, 235.0)
