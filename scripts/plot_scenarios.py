"""Pictures of the built-in synthetic scenarios for docs/synthetic.md.

For each scenario: the left image of the first frame, its ground-truth person
mask, the left image of the middle frame, and a top view of every person's
path (torso centre, with the facing direction every 10 frames).

    python scripts/plot_scenarios.py [--out docs/images] [--scenario NAME ...]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from torchtrack.synth import iter_frames, load_scenario, scenario_names  # noqa: E402


def plot(name: str, out: Path) -> Path:
    sc = load_scenario(name)
    first = next(iter_frames(sc, stop=1))
    mid_k = sc.frames // 2
    mid = next(iter_frames(sc, start=mid_k, stop=mid_k + 1))
    fig, ax = plt.subplots(1, 4, figsize=(16, 3.4), gridspec_kw={"width_ratios": [1, 1, 1, 0.8]})
    ax[0].imshow(first.left.numpy(), cmap="gray", vmin=0, vmax=255)
    ax[0].set_title(f"{name}: left, frame 0")
    mask = first.mask.numpy()
    colours = np.array([[0, 0, 0], [230, 80, 40], [40, 140, 230], [60, 200, 90], [200, 200, 40]], np.uint8)
    ax[1].imshow(colours[np.clip(mask, 0, len(colours) - 1)])
    ax[1].set_title("ground-truth mask, frame 0 (1 = target)")
    ax[2].imshow(mid.left.numpy(), cmap="gray", vmin=0, vmax=255)
    ax[2].set_title(f"left, frame {mid_k}")
    for a in ax[:3]:
        a.axis("off")
    top = ax[3]
    for person in sc.scene.people:
        q = np.array([person.state(k, sc.scene.fps) for k in range(sc.frames)])
        col = colours[min(person.id, len(colours) - 1)] / 255.0
        top.plot(q[:, 3], q[:, 5], color=col, label=f"person {person.id}")
        k = np.arange(0, sc.frames, 10)
        top.quiver(q[k, 3], q[k, 5], np.sin(q[k, 1]), np.cos(q[k, 1]), color=col, angles="xy",
                   scale_units="xy", scale=3.0, width=0.012)
    for prop in sc.scene.props:
        x, z = prop.position
        if prop.kind == "pillar":
            top.add_patch(plt.Circle((x, z), prop.size[0] / 2, color="0.5"))
        else:
            top.add_patch(plt.Rectangle((x - prop.size[0] / 2, z - prop.size[2] / 2), prop.size[0],
                                        prop.size[2], color="0.5"))
    half = sc.scene.width / (2 * sc.scene.f)
    zs = np.array([0.0, sc.scene.wall_z])
    top.plot(-half * zs, zs, "k:", lw=0.8)
    top.plot(half * zs, zs, "k:", lw=0.8)
    top.plot([0], [0], "k^")
    top.set_xlim(-3.5, 3.5)
    top.set_ylim(-0.3, sc.scene.wall_z)
    top.set_aspect("equal")
    top.set_xlabel("x (m)")
    top.set_ylabel("z (m)")
    top.set_title("top view (arrows: facing)")
    top.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    path = out / f"scenario_{name}.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs/images"))
    ap.add_argument("--scenario", nargs="*", default=None, help="names (default: all built-in)")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for name in args.scenario or scenario_names():
        print(plot(name, args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
