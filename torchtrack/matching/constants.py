"""Constants shared by the matching modules: infinity, the padding grey level and the compiled window limit."""
from __future__ import annotations

_INF = float("inf")
# Grey level of the padding beyond the image: a window reaching into it costs at least _FAR - 255 >= _FAR / 2,
# above any real SAD (at most W^2 * 255 < _FAR / 2 for W <= 45), so it is never a best cost.
_FAR = 2.0 ** 20
_MAX_COMPILED_WINDOW = 45
