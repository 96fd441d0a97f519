"""The track metrics of torchtrack.evaluation against hand-computed figures."""
from __future__ import annotations

import math

import numpy as np
import pytest

from torchtrack.evaluation import (correct_candidate, heading_error_deg, reported_is_correct, track_metrics,
                                   wrap_angle)


def _states(ry_deg, x=0.0):
    s = np.zeros((len(ry_deg), 12))
    s[:, 1] = np.radians(ry_deg)
    s[:, 3] = x
    return s


def test_heading_error_wraps_around():
    assert heading_error_deg(np.radians(179.0), np.radians(-179.0)) == pytest.approx(2.0)
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)


def test_rmse_max_and_survival_by_hand():
    gt = _states([0, 0, 0, 0])
    est = gt.copy()
    est[:, 3] = [0.0, 0.1, 0.2, 0.4]  # the last frame is beyond 30 cm
    m = track_metrics(est, gt)
    assert m["rmse_m"] == pytest.approx(math.sqrt((0.01 + 0.04 + 0.16) / 4))
    assert m["max_error_m"] == pytest.approx(0.4)
    assert m["survival"] == pytest.approx(0.75)


def _two_candidates(ry0, ry1, truth=0.0, frames=4):
    cand = np.zeros((frames, 2, 12))
    cand[:, 0, 1], cand[:, 1, 1] = np.radians(ry0), np.radians(ry1)
    return cand, np.ones((frames, 2), bool), _states([truth] * frames)


def test_reported_share_counts_either_mirror_near_the_truth():
    cand, alive, gt = _two_candidates(4.0, -3.0)  # both within 10 degrees; candidate 1 is the nearest
    reported = np.array([0, 1, 0, 1])
    est = cand[np.arange(4), reported]
    assert track_metrics(est, gt, candidates=cand, alive=alive, reported=reported)["reported_share"] == 1.0
    strict = track_metrics(est, gt, candidates=cand, alive=alive, reported=reported, same_deg=0.0)
    assert strict["reported_share"] == 0.5
    assert correct_candidate(cand, alive, gt).tolist() == [1, 1, 1, 1]


def test_reported_share_counts_the_far_mirror_as_wrong():
    cand, alive, gt = _two_candidates(5.0, 175.0)  # the front/back twins
    reported = np.array([1, 1, 0, 0])
    assert reported_is_correct(cand, alive, reported, gt).tolist() == [False, False, True, True]
    est = cand[np.arange(4), reported]
    m = track_metrics(est, gt, candidates=cand, alive=alive, reported=reported, skip=1)
    assert m["reported_share"] == pytest.approx(2 / 3)


def test_reported_share_when_no_candidate_is_close():
    cand, alive, gt = _two_candidates(40.0, -25.0)  # neither within 10 degrees: only the nearest counts
    assert reported_is_correct(cand, alive, np.array([0, 1, 1, 0]), gt).tolist() == [False, True, True, False]


def test_a_dead_slot_is_never_correct():
    cand, alive, gt = _two_candidates(2.0, 1.0)
    alive[:, 1] = False
    assert reported_is_correct(cand, alive, np.array([1, 0, 1, 0]), gt).tolist() == [False, True, False, True]
