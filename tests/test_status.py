"""batch_track's verdict per target (torchtrack.cli.status) on hand-made flag sequences."""
import doctest

import numpy as np
import pytest

import torchtrack.cli.status as status
from torchtrack.cli.status import FAILED_TO_START, LOST, TRACKED, LossMonitor, worst
from torchtrack.io import Calibration
from torchtrack.tracker import (FLAG_ENDED, FLAG_INCONSISTENT, FLAG_NO_OBSERVATION, FLAG_NO_SHAPE,
                                FLAG_OUT_OF_IMAGE)

Q = Calibration.from_height_tilt(300.0, 160.0, 120.0, 0.12, 1.2, 0.07).Q_cw
AHEAD = (0.0, 1.0, 4.0)  # torso centre 1 m above the floor, 4 m in front of the camera


def run(flags, lost_after=3, positions=None, alive_first=True):
    m = LossMonitor(lost_after)
    m.update(1, 0 if alive_first else FLAG_NO_OBSERVATION | FLAG_NO_SHAPE, alive_first, AHEAD, Q)
    for i, f in enumerate(flags):
        m.update(2 + i, f, True, AHEAD if positions is None else positions[i], Q)
    return m.result(1 + len(flags))


def test_observed_throughout_is_tracked():
    assert run([0, FLAG_NO_SHAPE, 0, 0]).status == TRACKED


def test_no_valid_observation_at_initialisation_fails_to_start():
    r = run([0, 0], alive_first=False)
    assert (r.status, r.frame) == (FAILED_TO_START, 1)
    assert "no valid observation of the target at initialisation" in r.reason


def test_no_alive_candidate_without_the_flag_fails_to_start_for_the_heading():
    m = LossMonitor(3)
    m.update(1, FLAG_NO_SHAPE, False, AHEAD, Q)
    assert m.result().status == FAILED_TO_START and "heading" in m.result().reason


@pytest.mark.parametrize("flag", [FLAG_NO_OBSERVATION, FLAG_INCONSISTENT, FLAG_NO_OBSERVATION | FLAG_NO_SHAPE])
def test_unobserved_longer_than_lost_after_is_lost(flag):
    r = run([0, flag, flag, flag, flag, 0, 0], lost_after=3)
    assert (r.status, r.frame, r.since) == (LOST, 6, 3)   # frames 3..6 unobserved: the 4th is over 3
    assert "more than 3 frames in a row" in r.reason and "candidates.lost_after = 3" in r.reason


def test_unobserved_exactly_lost_after_is_not_lost():
    n = FLAG_NO_OBSERVATION
    assert run([0, n, n, n, 0], lost_after=3).status == TRACKED


def test_an_observation_resets_the_count():
    n = FLAG_NO_OBSERVATION
    assert run([n, n, n, 0, n, n, n, 0], lost_after=3).status == TRACKED


def test_out_of_the_image_for_good_is_lost_where_it_left():
    o = FLAG_OUT_OF_IMAGE
    r = run([0, 0, o, o], lost_after=50)
    assert (r.status, r.frame) == (LOST, 4) and "left the image" in r.reason


def test_out_of_the_image_for_a_while_is_not_lost():
    o = FLAG_OUT_OF_IMAGE
    assert run([0, o, o, 0], lost_after=50).status == TRACKED


def test_off_the_floor_area_for_good_is_lost():
    up = (0.0, 6.6, 18.6)  # the invented state of a track that never saw its target
    r = run([0, 0, 0], lost_after=50, positions=[AHEAD, up, up])
    assert (r.status, r.frame) == (LOST, 3) and "floor area" in r.reason and "6.60 m" in r.reason
    behind = (0.0, 1.0, -2.0)
    r = run([0, 0], lost_after=50, positions=[AHEAD, behind])
    assert r.status == LOST and "behind the camera" in r.reason


def test_ended_frames_do_not_count():
    n, e = FLAG_NO_OBSERVATION, FLAG_ENDED | FLAG_NO_OBSERVATION
    assert run([n, n, e, e, e, e], lost_after=2).status == TRACKED


def test_the_earlier_of_two_reasons_counts():
    n, o = FLAG_NO_OBSERVATION, FLAG_OUT_OF_IMAGE
    r = run([n, n, n, o, o], lost_after=2)   # unobserved from frame 2, over 2 at frame 4; outside from 5
    assert (r.status, r.frame, r.since) == (LOST, 4, 2)


def test_worst():
    assert worst([]) == TRACKED
    assert worst([TRACKED, LOST]) == LOST
    assert worst([LOST, FAILED_TO_START, TRACKED]) == FAILED_TO_START


def test_doctests():
    assert doctest.testmod(status).failed == 0
    np.testing.assert_allclose(Q[1, 3], 1.2)


def test_sinking_under_half_the_starting_height_for_good_is_lost():
    low = (0.0, 0.45, 4.0)     # torso centre 0.45 m: under half of the 1 m it started at
    r = run([0] * 9, lost_after=50, positions=[AHEAD] * 5 + [low] * 4)
    assert (r.status, r.frame) == (LOST, 7) and "sank to 0.45 m" in r.reason and "1.00 m" in r.reason
    # sitting down on a chair (0.65 of the height) is not; sinking for a while and back is not
    seated = (0.0, 0.65, 4.0)
    assert run([0] * 9, lost_after=50, positions=[AHEAD] * 5 + [seated] * 4).status == TRACKED
    assert run([0] * 9, lost_after=50, positions=[AHEAD] * 5 + [low] * 3 + [AHEAD]).status == TRACKED


def _walk(headings, speed=0.04, doubt=45.0, frames=5):
    """A target walking straight away from the camera (+z) at ``speed`` m/frame with the given reported
    headings (degrees) from frame 2 on."""
    m = LossMonitor(50, doubt, frames)
    m.update(1, 0, True, AHEAD, Q, heading=0.0)
    for i, h in enumerate(headings):
        p = (AHEAD[0], AHEAD[1], AHEAD[2] + speed * (i + 1))
        m.update(2 + i, 0, True, p, Q, heading=np.radians(h))
    return m.result(1 + len(headings))


def test_a_heading_away_from_the_walking_direction_is_lost():
    assert _walk([5.0] * 20).status == TRACKED                     # facing the way it walks
    r = _walk([5.0] * 8 + [80.0] * 6 + [5.0] * 6)                  # sideways on frames 10-15
    assert (r.status, r.since, r.frame) == (LOST, 10, 14) and "45 deg" in r.reason
    assert _walk([5.0] * 8 + [80.0] * 4 + [5.0] * 8).status == TRACKED   # 4 frames: not enough
    assert _walk([-170.0] * 20).status == LOST                     # walking backwards throughout
    # standing (slower than WALK_SPEED): the heading may be anything; the test off
    assert _walk([90.0] * 20, speed=0.01).status == TRACKED
    assert _walk([90.0] * 20, doubt=0.0).status == TRACKED


def test_the_default_doubt_needs_three_frames():
    # candidates.heading_doubt_frames = 3 (chosen on the suite's tuning seeds; docs/evaluation.md)
    from torchtrack.config import Config
    m = LossMonitor.from_config(Config())
    assert (m.heading_doubt, m.heading_doubt_frames) == (45.0, 3)
    r = _walk([5.0] * 8 + [80.0] * 3 + [5.0] * 8, frames=m.heading_doubt_frames)
    assert (r.status, r.since, r.frame) == (LOST, 10, 12)
    assert _walk([5.0] * 8 + [80.0] * 2 + [5.0] * 9, frames=m.heading_doubt_frames).status == TRACKED


def test_from_config_takes_the_candidates_limits():
    from torchtrack.config import Config
    m = LossMonitor.from_config(Config().replace(**{"candidates.heading_doubt": 30.0,
                                                    "candidates.heading_doubt_frames": 7}))
    assert (m.lost_after, m.heading_doubt, m.heading_doubt_frames) == (50, 30.0, 7)
