"""The track metrics of torchtrack.metrics against hand-computed figures."""
from __future__ import annotations

import math

import numpy as np
import pytest

from torchtrack.metrics import (candidate_choice, correct_candidate, correct_frames, failure_frame,
                                heading_error_deg, lost_frames, pool_metrics, track_metrics)
from torchtrack.state import wrap_angle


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


def test_candidate_choice_counts_either_mirror_near_the_truth():
    cand, alive, gt = _two_candidates(4.0, -3.0)  # both within 10 degrees; candidate 1 is the nearest
    reported = np.array([0, 1, 0, 1])
    est = cand[np.arange(4), reported]
    assert track_metrics(est, gt, candidates=cand, alive=alive, reported=reported)["candidate_choice"] == 1.0
    strict = track_metrics(est, gt, candidates=cand, alive=alive, reported=reported, same_deg=0.0)
    assert strict["candidate_choice"] == 0.5
    assert correct_candidate(cand, alive, gt).tolist() == [1, 1, 1, 1]


def test_candidate_choice_counts_the_far_mirror_as_wrong():
    cand, alive, gt = _two_candidates(5.0, 175.0)  # the front/back twins
    reported = np.array([1, 1, 0, 0])
    assert candidate_choice(cand, alive, reported, gt).tolist() == [False, False, True, True]
    est = cand[np.arange(4), reported]
    m = track_metrics(est, gt, candidates=cand, alive=alive, reported=reported, skip=1)
    assert m["candidate_choice"] == pytest.approx(2 / 3)


def test_candidate_choice_when_no_candidate_is_close():
    cand, alive, gt = _two_candidates(40.0, -25.0)  # neither within 10 degrees: only the nearest counts
    assert candidate_choice(cand, alive, np.array([0, 1, 1, 0]), gt).tolist() == [False, True, True, False]


def test_a_dead_slot_is_never_correct():
    cand, alive, gt = _two_candidates(2.0, 1.0)
    alive[:, 1] = False
    assert candidate_choice(cand, alive, np.array([1, 0, 1, 0]), gt).tolist() == [False, True, False, True]


# ---------------------------------------------------------------- correct share, lost frames, failures


def _track(T=60, K=2, err_m=0.0, err_deg=0.0):
    """A track of ``T`` frames whose every candidate is ``err_m`` to the side and ``err_deg`` off."""
    gt = _states([0.0] * T)
    cand = np.repeat(gt[:, None], K, axis=1)
    cand[:, :, 3] += err_m
    cand[:, :, 1] += np.radians(err_deg)
    return cand, np.ones((T, K), bool), np.zeros(T, np.int64), gt


def _metrics(cand, alive, reported, gt, skip=0):
    est = cand[np.arange(len(reported)), reported]
    return track_metrics(est, gt, candidates=cand, alive=alive, reported=reported, skip=skip)


def test_a_perfect_track():
    m = _metrics(*_track())
    assert m["correct_share"] == m["candidate_choice"] == 1.0
    assert m["lost_share"] == 0.0
    assert m["track_failure"] is False and m["failure_frame"] is None


def test_survival_zero_scores_correct_share_zero():
    # Every candidate alive but 4 m off: the candidate choice (the old "reported share") calls it 1.00.
    cand, alive, reported, gt = _track(err_m=4.0)
    m = _metrics(cand, alive, reported, gt, skip=8)
    assert m["survival"] == 0.0
    assert m["candidate_choice"] == 1.0
    assert m["correct_share"] == 0.0 and m["lost_share"] == 1.0
    assert m["track_failure"] and m["failure_frame"] == 0


def test_all_candidates_dead_is_lost_from_the_start():
    cand, alive, reported, gt = _track()
    alive[:] = False  # on the truth but dead: slot 0 reported as the fallback
    m = _metrics(cand, alive, reported, gt)
    assert m["correct_share"] == 0.0 and m["lost_share"] == 1.0 and m["failure_frame"] == 0


def test_heading_far_off_is_not_correct():
    cand, alive, reported, gt = _track(err_deg=40.0)  # position exact, heading 40 degrees off
    m = _metrics(cand, alive, reported, gt)
    assert m["survival"] == 1.0
    assert m["correct_share"] == 0.0 and m["track_failure"]


def test_thresholds_are_inclusive():
    cand, alive, reported, gt = _track(err_m=0.299, err_deg=9.9)
    assert _metrics(cand, alive, reported, gt)["correct_share"] == 1.0
    cand, alive, reported, gt = _track(err_m=0.301)
    assert _metrics(cand, alive, reported, gt)["correct_share"] == 0.0


def test_a_three_frame_glitch_is_not_a_failure():
    cand, alive, reported, gt = _track()
    cand[20:23, :, 3] += 0.5  # every candidate off for 3 frames, then back
    m = _metrics(cand, alive, reported, gt)
    assert m["lost_share"] == pytest.approx(3 / 60)
    assert m["correct_share"] == pytest.approx(57 / 60)
    assert not m["track_failure"] and m["failure_frame"] is None


def test_lost_for_good_at_frame_40_fails_at_40():
    cand, alive, reported, gt = _track()
    cand[20:23, :, 3] += 0.5  # an earlier glitch does not count: it recovered
    cand[40:, :, 3] += 1.0
    m = _metrics(cand, alive, reported, gt)
    assert m["track_failure"] and m["failure_frame"] == 40


def test_a_short_recovery_does_not_end_a_failure():
    cand, alive, reported, gt = _track()
    cand[40:, :, 3] += 1.0
    cand[45:54, :, 3] -= 1.0  # 9 correct frames: one too few
    m = _metrics(cand, alive, reported, gt)
    assert m["failure_frame"] == 40
    cand[54, :, 3] -= 1.0     # 10 in a row: recovered, the failure is the next loss
    assert _metrics(cand, alive, reported, gt)["failure_frame"] == 55


def test_recovery_up_to_the_end_counts_when_fewer_frames_remain():
    cand, alive, reported, gt = _track()
    cand[55:57, :, 3] += 1.0  # lost 55-56, correct 57-59 (the last three frames)
    assert not _metrics(cand, alive, reported, gt)["track_failure"]
    cand[58:, :, 3] += 1.0    # lost again on the last two frames: frame 57 alone is no recovery
    assert _metrics(cand, alive, reported, gt)["failure_frame"] == 55


def test_wrong_choice_is_neither_correct_nor_lost():
    # The right candidate is alive but the back-facing twin is reported: not lost, not correct.
    cand, alive, reported, gt = _track()
    cand[:, 1, 1] = np.radians(180.0)
    reported[:] = 1
    m = _metrics(cand, alive, reported, gt)
    assert m["correct_share"] == 0.0 and m["lost_share"] == 0.0 and m["candidate_choice"] == 0.0
    # Never lost, so no track failure, though never correct either.
    assert not m["track_failure"]


def test_elimination_window_left_out_of_the_shares_but_not_of_failures():
    cand, alive, reported, gt = _track(T=30)
    cand[:8, :, 3] += 1.0  # lost during the 8-frame window, then correct
    m = _metrics(cand, alive, reported, gt, skip=8)
    assert m["correct_share"] == 1.0 and m["lost_share"] == 0.0 and m["scored_frames"] == 22
    assert not m["track_failure"]


def test_frame_numbers_and_missing_truth():
    cand, alive, reported, gt = _track(T=20)
    gt[5] = np.nan            # the person absent at row 5: left out
    cand[12:, :, 3] += 1.0
    est = cand[:, 0]
    m = track_metrics(est, gt, candidates=cand, alive=alive, reported=reported, frames=np.arange(1, 21))
    assert m["frames"] == 19 and m["scored_frames"] == 19
    assert m["failure_frame"] == 13


def test_verdict_functions_by_hand():
    cand, alive, reported, gt = _track(T=4)
    cand[1, 0, 3] = 0.5                    # the reported slot off, slot 1 right
    cand[2, :, 3] = 0.5                    # both off
    alive[3, 0] = False                    # the reported slot dead
    assert correct_frames(cand, alive, reported, gt).tolist() == [True, False, False, False]
    assert lost_frames(cand, alive, gt).tolist() == [False, False, True, False]
    assert failure_frame(np.array([True, False, False, False]), np.array([False, False, True, False])) == 2


def test_pooled_shares_are_weighted_by_frames():
    a = _metrics(*_track(T=10))
    cand, alive, reported, gt = _track(T=30, err_m=1.0)
    b = _metrics(cand, alive, reported, gt)
    m = pool_metrics([a, b], {})
    assert m["correct_share"] == pytest.approx(10 / 40)
    assert m["track_failures"] == 1 and m["track_failure"] and m["failure_frame"] == 0
