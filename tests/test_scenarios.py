"""The paper's experiments on the synthetic scenarios (docs/evaluation.md), against the renderer's truth.

Slow (each scenario is 90-100 frames at 320x240): ``make test-all`` runs them,
``scripts/eval_scenarios.py`` prints the same figures as a table. Targets that
the tracker does not reach today are marked ``xfail`` with the figure measured,
so that a regression and an improvement both show.
"""
import pytest

from torchtrack.cli.eval_scenarios import evaluate
from torchtrack.config import Config
from torchtrack.synth.scenarios import load_scenario

pytestmark = pytest.mark.slow

SCENARIOS = ("rotate", "cross", "overlap", "approach", "occlude")
# Last measured 2026-12-24 (the five as one batch, one thread; README, docs/tracking.md): rotate 8.8 cm /
# 9.9 deg / correct 0.51, a failure at frame 62; overlap correct 0.92, a failure at frame 88; occlude
# 4.2 cm / correct 1.00 (its entries below are kept: its re-acquisition is a knife edge,
# docs/notes/2026-12-24-facing.md). A target listed here was not reached on 2026-12-17:
# rotate 7.1 cm / 9.6 deg / correct share 0.53, a track failure at frame 57 (the walking-direction
# term lags the steady turn); cross correct 0.83; overlap 6.6 cm, correct 0.93, a failure at frame 88
# (3.4 cm before the predicted vertex row became the head's silhouette top, 4.2 cm with body size and
# the old vertex: its height is estimated 5-9 cm low after the overlap); occlude 6.7 cm, survival 0.99,
# correct 0.76 (re-acquisition after the pillar is chaotic: 16.1 cm with shape.occl_ratio 0.5).
# Ablations (docs/results/scenarios.md): rotate without shape 8.4 cm against 7.1 (the walking
# direction now holds the heading that W_s held); overlap with the flow-only region survives (1.00).
NOT_YET = {
    ("cross", "depth_only"), ("rotate", "no_shape"), ("overlap", "flow_only"),
    ("rotate", "rmse"), ("rotate", "heading"), ("rotate", "correct"), ("rotate", "failure"),
    ("cross", "correct"), ("cross", "failure"),
    ("overlap", "rmse"), ("overlap", "correct"), ("overlap", "failure"),
    ("occlude", "survival"), ("occlude", "rmse"), ("occlude", "correct"), ("occlude", "failure"),
}


@pytest.fixture(scope="module")
def report():
    cfg = Config()
    return evaluate([load_scenario(s) for s in SCENARIOS], cfg, ablations=True)


def _check(name, what, ok, figure):
    if (name, what) in NOT_YET and not ok:
        pytest.xfail(f"{name}: {what} target not reached yet ({figure}); see docs/tracking.md")
    assert ok, f"{name}: {what} = {figure}"


@pytest.mark.parametrize("name", SCENARIOS)
def test_targets(report, name):
    e = report[name]
    checks = [
        ("survival", e["survival"] == 1.0, f"survival {e['survival']:.2f}"),
        ("rmse", e["rmse_m"] <= 0.05, f"RMSE {100 * e['rmse_m']:.1f} cm"),
        ("heading", e["heading_median_deg"] <= 10.0, f"heading {e['heading_median_deg']:.1f} deg"),
        ("correct", e["correct_share"] >= 0.95, f"correct share {e['correct_share']:.2f}"),
        ("failure", not e["track_failure"], f"track failure at frame {e['failure_frame']}"),
    ]
    # Every target is asserted, the ones not yet reached last, so that one of them does not
    # hide a regression of another.
    for what, ok, figure in sorted(checks, key=lambda c: (name, c[0]) in NOT_YET):
        _check(name, what, ok, figure)


def test_without_shape_rotate_drifts(report):
    full, ablated = report["rotate"]["rmse_m"], report["rotate"]["ablations"]["no_shape"]["rmse_m"]
    _check("rotate", "no_shape", ablated >= 2 * full, f"{100 * ablated:.1f} vs {100 * full:.1f} cm")


def test_flow_only_fails_on_overlap(report):
    s = report["overlap"]["ablations"]["flow_only"]["survival"]
    _check("overlap", "flow_only", s < 1.0 and report["overlap"]["survival"] == 1.0, f"survival {s:.2f}")


def test_depth_only_fails_on_cross(report):
    s = report["cross"]["ablations"]["depth_only"]["survival"]
    _check("cross", "depth_only", s < 1.0 and report["cross"]["survival"] == 1.0, f"survival {s:.2f}")
