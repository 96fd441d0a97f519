"""Evaluate SAD disparity and flow on real Middlebury images (and synthetic scenes), beside OpenCV.

Usage:
    python scripts/eval_matching.py [--data ROOT] [--json PATH] [--out DIR] [--set matching.c_d=30 ...]

ROOT (default ``../shared/data`` beside the repository, or ``$TORCHTRACK_DATA``)
holds ``middlebury-stereo/<scene>/`` and ``middlebury-flow/<scene>/`` as its
README describes; every scene found there is evaluated. For each stereo scene
the table compares this matcher with OpenCV StereoBM (same window, 64
disparities); for each flow scene with OpenCV Farneback and DIS. Columns:
coverage (valid share of known pixels), bad > 1 px, bad > 2 px and MAE on the
valid pixels, bad > 1 px counting invalid pixels as wrong; EPE for flow. The
synthetic scenes of ``torchtrack.synth`` (when importable) add EPE/MAE against
the renderer's ground truth on this matcher's valid pixels. One picture per
scene, like the paper's Fig. 8 (invalid pixels white), goes to ``--out``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch
import yaml

from torchtrack.config import load_config
from torchtrack.matching import disparity, optical_flow, search_range

REPO = Path(__file__).resolve().parents[2]


def default_data_root() -> Path:
    return Path(os.environ.get("TORCHTRACK_DATA", REPO.parent / "shared" / "data"))


def read_grey(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise FileNotFoundError(path)
    return img


def read_flo(path: Path) -> np.ndarray:
    """Middlebury .flo: float32 magic 202021.25, int32 width, height, then H*W*(u, v)."""
    raw = np.fromfile(path, dtype="<f4")
    if raw[0] != np.float32(202021.25):
        raise ValueError(f"{path}: not a .flo file")
    w, h = raw[1:3].view("<i4")
    return raw[3:3 + h * w * 2].reshape(h, w, 2)


def stereo_metrics(disp: np.ndarray, valid: np.ndarray, gt: np.ndarray, known: np.ndarray) -> dict:
    v = valid & known
    err = np.abs(disp - gt)
    n_known, n_valid = known.sum(), max(v.sum(), 1)
    return {
        "coverage": float(v.sum() / n_known),
        "bad1": float((err[v] > 1).sum() / n_valid),
        "bad2": float((err[v] > 2).sum() / n_valid),
        "mae": float(err[v].mean()) if v.any() else float("nan"),
        "bad1_all": float(((err > 1) & v).sum() + (known & ~v).sum()) / float(n_known),
        "bad2_all": float(((err > 2) & v).sum() + (known & ~v).sum()) / float(n_known),
    }


def flow_metrics(flow: np.ndarray, valid: np.ndarray, gt: np.ndarray, known: np.ndarray) -> dict:
    v = valid & known
    epe = np.linalg.norm(flow - gt, axis=-1)
    return {"coverage": float(v.sum() / known.sum()),
            "epe": float(epe[v].mean()) if v.any() else float("nan"),
            "epe_all_known_zero_if_invalid": float(np.where(v, epe, np.linalg.norm(gt, axis=-1))[known].mean())}


def to_tensor(img: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(img.astype(np.float32))[None]


def eval_stereo(scene: Path, cfg, pictures: Path | None) -> dict:
    meta = yaml.safe_load((scene / "scene.yaml").read_text())
    left, right = read_grey(scene / "left.png"), read_grey(scene / "right.png")
    gt = cv2.imread(str(scene / meta["gt"]), cv2.IMREAD_UNCHANGED).astype(np.float32) / meta["gt_scale"]
    known = gt > 0
    t0 = time.perf_counter()
    res = disparity(to_tensor(left), to_tensor(right), cfg)
    t_ours = time.perf_counter() - t0
    ours = stereo_metrics(res.disp[0].numpy(), res.disp_valid[0].numpy(), gt, known)
    ours["seconds"] = t_ours
    bm = cv2.StereoBM_create(numDisparities=64, blockSize=cfg.matching.sad_window)
    raw = bm.compute(left, right).astype(np.float32) / 16.0
    ref = stereo_metrics(raw, raw >= 0, gt, known)
    if pictures is not None:
        picture_stereo(scene.name, left, res.disp[0].numpy(), res.disp_valid[0].numpy(), raw, raw >= 0, gt,
                       pictures / f"matching_{scene.name}.png")
    return {"torchtrack": ours, "stereobm": ref, "d_max": search_range(cfg, left.shape[1])[0]}


def eval_flow(scene: Path, cfg, pictures: Path | None) -> dict:
    meta = yaml.safe_load((scene / "scene.yaml").read_text())
    f0, f1 = read_grey(scene / meta["frame0"]), read_grey(scene / meta["frame1"])
    gt = read_flo(scene / meta["gt"])
    known = (np.abs(gt) < 1e9).all(-1)
    gt = np.where(known[..., None], gt, 0.0)
    # The flow at t (docs/method.md section 5) is on t's grid and points from t-1 to t: with t-1 = frame1
    # and t = frame0 it is -gt
    t0 = time.perf_counter()
    res = optical_flow(to_tensor(f1), to_tensor(f0), cfg)
    t_ours = time.perf_counter() - t0
    ours_flow, ours_valid = -res.flow[0].numpy(), res.flow_valid[0].numpy()
    ours = flow_metrics(ours_flow, ours_valid, gt, known)
    ours["seconds"] = t_ours
    farn = cv2.calcOpticalFlowFarneback(f0, f1, None, 0.5, 3, 15, 3, 5, 1.2, 0)
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM).calc(f0, f1, None)
    dense = np.ones(known.shape, bool)
    out = {"torchtrack": ours, "farneback": flow_metrics(farn, dense, gt, known),
           "dis": flow_metrics(dis, dense, gt, known), "radius": search_range(cfg, f0.shape[1])[1]}
    if pictures is not None:
        picture_flow(scene.name, f0, ours_flow, ours_valid, gt, known, pictures / f"matching_{scene.name}.png")
    return out


def eval_synthetic(cfg, frames: int) -> dict:
    try:
        from torchtrack.synth import iter_frames, load_scenario, scenario_names
    except ImportError:
        return {}
    out = {}
    for name in scenario_names():
        sc = load_scenario(name, frames=frames)
        fr = list(iter_frames(sc))
        epe, mae, cov_f, cov_d = [], [], [], []
        for prev, cur in zip(fr[:-1], fr[1:]):
            f = optical_flow(prev.left[None].float().cpu(), cur.left[None].float().cpu(), cfg)
            d = disparity(cur.left[None].float().cpu(), cur.right[None].float().cpu(), cfg)
            fv = f.flow_valid[0] & cur.flow_valid.cpu()
            dv = d.disp_valid[0]
            epe.append((f.flow[0] - cur.flow.cpu()).norm(dim=-1)[fv])
            mae.append((d.disp[0] - cur.disparity.cpu()).abs()[dv])
            cov_f.append(float(fv.float().mean()))
            cov_d.append(float(dv.float().mean()))
        epe, mae = torch.cat(epe), torch.cat(mae)
        out[name] = {"flow_epe": float(epe.mean()) if epe.numel() else float("nan"),
                     "flow_coverage": float(np.mean(cov_f)),
                     "disp_mae": float(mae.mean()) if mae.numel() else float("nan"),
                     "disp_bad1": float((mae > 1).float().mean()) if mae.numel() else float("nan"),
                     "disp_coverage": float(np.mean(cov_d)),
                     "frames": len(fr), "size": list(fr[0].left.shape[::-1])}
    return out


# ---------------------------------------------------------------- pictures


def _disp_rgb(disp, valid, vmax):
    import matplotlib

    rgb = matplotlib.colormaps["viridis"](np.clip(disp / max(vmax, 1e-6), 0, 1))[..., :3]
    rgb[~valid] = 1.0
    return rgb


def picture_stereo(name, left, disp, valid, bm, bm_valid, gt, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    vmax = float(gt.max())
    fig, ax = plt.subplots(1, 4, figsize=(16, 3.6))
    for a, img, title in zip(ax, [np.stack([left / 255.0] * 3, -1), _disp_rgb(disp, valid, vmax),
                                  _disp_rgb(bm, bm_valid, vmax), _disp_rgb(gt, gt > 0, vmax)],
                             ["left", "torchtrack disparity", "StereoBM", "ground truth"]):
        a.imshow(img)
        a.set_title(f"{name}: {title}")
        a.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def picture_flow(name, frame, flow, valid, gt, known, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(12, 4.4))
    for a, f, ok, title in ((ax[0], flow, valid, "torchtrack flow (invalid white)"),
                            (ax[1], gt, known, "ground truth")):
        bg = np.stack([frame / 255.0 * 0.6 + 0.4] * 3, -1)
        bg[~ok] = 1.0
        a.imshow(bg)
        step = 8
        ys, xs = np.mgrid[step // 2:frame.shape[0]:step, step // 2:frame.shape[1]:step]
        sel = ok[ys, xs]
        a.quiver(xs[sel], ys[sel], f[ys, xs, 0][sel], f[ys, xs, 1][sel], color="crimson", angles="xy",
                 scale_units="xy", scale=0.4, width=0.002)
        a.set_title(f"{name}: {title}")
        a.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


# ---------------------------------------------------------------- table


def print_table(results: dict) -> None:
    print(f"{'scene':<12} {'method':<11} {'coverage':>8} {'bad>1':>7} {'bad>2':>7} {'MAE':>6} {'bad>1 all':>9}")
    for scene, r in results["stereo"].items():
        for method in ("torchtrack", "stereobm"):
            m = r[method]
            print(f"{scene:<12} {method:<11} {m['coverage']:8.1%} {m['bad1']:7.1%} {m['bad2']:7.1%} "
                  f"{m['mae']:6.2f} {m['bad1_all']:9.1%}")
    print()
    print(f"{'scene':<12} {'method':<11} {'coverage':>8} {'EPE':>7}")
    for scene, r in results["flow"].items():
        for method in ("torchtrack", "farneback", "dis"):
            m = r[method]
            print(f"{scene:<12} {method:<11} {m['coverage']:8.1%} {m['epe']:7.3f}")
    if results.get("synthetic"):
        print()
        print(f"{'synthetic':<12} {'flow cov':>8} {'EPE':>7} {'disp cov':>8} {'MAE':>6} {'bad>1':>7}")
        for scene, m in results["synthetic"].items():
            print(f"{scene:<12} {m['flow_coverage']:8.1%} {m['flow_epe']:7.3f} {m['disp_coverage']:8.1%} "
                  f"{m['disp_mae']:6.2f} {m['disp_bad1']:7.1%}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=None, help="data root (default ../shared/data)")
    ap.add_argument("--json", type=Path, default=None, help="write the figures as JSON here")
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "images", help="folder for the pictures")
    ap.add_argument("--no-pictures", action="store_true")
    ap.add_argument("--config", action="append", default=[], help="YAML config file(s)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override")
    ap.add_argument("--synth-frames", type=int, default=3, help="frames per synthetic scenario (0: skip)")
    args = ap.parse_args(argv)
    cfg = load_config(args.config, args.set)
    root = args.data or default_data_root()
    if not root.is_dir():
        print(f"data root {root} not found (pass --data or set TORCHTRACK_DATA)", file=sys.stderr)
        return 2
    pictures = None if args.no_pictures else args.out
    if pictures is not None:
        pictures.mkdir(parents=True, exist_ok=True)
    results = {"stereo": {}, "flow": {}}
    for scene in sorted((root / "middlebury-stereo").glob("*/scene.yaml")):
        results["stereo"][scene.parent.name] = eval_stereo(scene.parent, cfg, pictures)
    for scene in sorted((root / "middlebury-flow").glob("*/scene.yaml")):
        results["flow"][scene.parent.name] = eval_flow(scene.parent, cfg, pictures)
    if args.synth_frames > 1:
        results["synthetic"] = eval_synthetic(cfg, args.synth_frames)
    results["overrides"] = args.set
    print_table(results)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
