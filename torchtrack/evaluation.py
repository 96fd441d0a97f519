"""Moved to torchtrack.metrics."""
from torchtrack.metrics import *  # noqa: F401,F403
from torchtrack.metrics import (LOST_M, RECOVER_FRAMES, SAME_DEG, __all__, candidate_choice,  # noqa: F401
                                candidate_is_correct, correct_candidate, correct_frames, failure_frame,
                                heading_error_deg, lost_frames, pool_metrics, position_error_m, track_metrics)
