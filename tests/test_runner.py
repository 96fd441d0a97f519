"""The one tracking loop (torchtrack.runner.run) with a stand-in tracker: frames, ends, errors."""
import pytest
import torch

from torchtrack.runner import Frame, Targets, TrackingError, run, tracker_boxes


class FakeTracker:
    """Records what it is fed; returns an output from the second frame on (as the tracker does)."""

    def __init__(self, fail_at=None):
        self.calls, self.fail_at = [], fail_at

    def update(self, left, right, active):
        t = len(self.calls)
        self.calls.append(active.clone())
        if t == self.fail_at:
            raise ValueError("boom")
        return None if t == 0 else f"out{t}"


def _read(S, valid=None):
    def read(t):
        v = torch.ones(S, dtype=torch.bool) if valid is None else valid(t)
        return Frame(torch.full((S, 2, 2), float(t)), torch.zeros(S, 2, 2), v)
    return read


def test_every_frame_of_the_longest_sequence_and_the_ended_are_frozen():
    trk, seen, clock = FakeTracker(), [], {}
    steps = list(run(trk, _read(2), [3, 5], progress=seen.append, clock=clock))
    assert [s.t for s in steps] == [0, 1, 2, 3, 4]
    assert steps[0].out is None and steps[1].out == "out1"
    assert [c.tolist() for c in trk.calls] == [[True, True]] * 3 + [[False, True]] * 2
    assert seen == [2, 2, 2, 1, 1]
    assert clock["read_s"] >= 0 and clock["track_s"] >= 0 and all(s.seconds >= 0 for s in steps)
    assert float(steps[3].frame.left[0, 0, 0]) == 3.0


def test_an_unreadable_frame_is_inactive():
    trk = FakeTracker()
    list(run(trk, _read(2, valid=lambda t: torch.tensor([t != 1, True])), [3, 3]))
    assert trk.calls[1].tolist() == [False, True]


def test_stop_ends_the_loop_before_the_next_frame():
    trk = FakeTracker()
    steps = list(run(trk, _read(1), [10], stop=lambda: len(trk.calls) >= 4))
    assert len(steps) == 4 and len(trk.calls) == 4


def test_the_trackers_errors_are_told_from_the_callers():
    with pytest.raises(TrackingError, match="frame 2: ValueError: boom") as e:
        list(run(FakeTracker(fail_at=2), _read(1), [5]))
    assert e.value.frame == 2 and isinstance(e.value.cause, ValueError)

    def bad_read(t):
        raise OSError("unreadable")
    with pytest.raises(OSError, match="unreadable"):
        list(run(FakeTracker(), bad_read, [5]))
    with pytest.raises(KeyError):            # the caller's own error passes as it is
        for step in run(FakeTracker(), _read(1), [5]):
            raise KeyError("caller")


def test_targets_and_boxes():
    t = Targets.of([2, 0, 1], [(10.0, 20.0, 30.0, 40.0), None, (1.5, 2.0, 7.5, 9.0)])
    assert t.seq == [0, 0, 2] and t.first == [0, 2, 2]
    assert t.boxes[0].tolist() == [10.0, 20.0, 29.0, 39.0] and torch.isnan(t.boxes[1]).all()
    assert tracker_boxes([None, None]) is None
    assert list(run(FakeTracker(), _read(0), [])) == []
