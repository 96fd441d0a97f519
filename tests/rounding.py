"""Tolerances for comparing one float computation evaluated at two batch shapes.

A batched call and a one-by-one call of the same float computation need not
agree bit for bit on every CPU:

- the BLAS behind ``@``, ``einsum`` and ``matmul`` (MKL on x86-64) picks its
  kernel, blocking and summation order by the shape of the whole call and by
  the CPU's instruction set (AVX2 against AVX-512; ``MKL_CBWR`` selects one);
- ATen's vectorised elementwise loops finish the last elements of a tensor with
  scalar code, and transcendental functions (``sin``, ``exp``, ...) are then
  computed by another implementation (SLEEF in the vector lanes, libm in the
  tail), and products and sums may be contracted into FMAs in one path and not
  the other; which elements fall in the tail depends on the tensor's size.

Each elementary operation of either evaluation rounds its exact result by at
most half an ulp, so along a chain of ``depth`` dependent operations whose
intermediates are at most ``magnitude`` in size, each evaluation is within
about ``depth * eps / 2 * magnitude`` of the exact value (first order, no
cancellation amplifying it), and two evaluations differ by at most

    ``depth * eps * magnitude``          (``eps``: the dtype's ulp at 1.0)

:func:`rounding_tol` returns this bound; each test states the depth and the
magnitude it uses. Integer and boolean outputs are compared exactly only where
they cannot hinge on a float tie (a comparison whose two sides are within the
bound); tests whose inputs could sit on such a tie either check that they do
not (a margin larger than the bound) or leave those elements out.
"""
from __future__ import annotations

import pytest
import torch

#: Marks the tests that compare a batched computation with the same one run at another
#: shape; ``make test`` reruns them under ``MKL_CBWR=AVX2 ATEN_CPU_CAPABILITY=avx2``.
batch_invariance = pytest.mark.batch_invariance


def eps(dtype: torch.dtype) -> float:
    """One ulp at 1.0 of ``dtype`` (``2^-23`` for float32, ``2^-52`` for float64)."""
    return torch.finfo(dtype).eps


def rounding_tol(dtype: torch.dtype, depth: int, magnitude: float) -> float:
    """Largest difference of two evaluations of a ``depth``-deep computation with intermediates
    up to ``magnitude``: ``depth * eps(dtype) * magnitude`` (see the module docstring)."""
    if depth < 1 or not magnitude >= 0:
        raise ValueError(f"depth must be >= 1 and magnitude >= 0, got {depth}, {magnitude}")
    return depth * eps(dtype) * float(magnitude)


def magnitude(*tensors: torch.Tensor) -> float:
    """The largest finite absolute value among ``tensors`` (at least 1e-30)."""
    best = 1e-30
    for t in tensors:
        t = t.detach()
        if t.is_floating_point():
            finite = t[torch.isfinite(t)]
            if finite.numel():
                best = max(best, float(finite.abs().max()))
    return best


def assert_rounding_close(got: torch.Tensor, want: torch.Tensor, depth: int, scale: float | None = None,
                          where: torch.Tensor | None = None, msg: str = "") -> None:
    """``got`` equals ``want`` to :func:`rounding_tol` of their dtype with ``depth`` and
    ``scale`` (default: the largest magnitude of either), on the elements ``where`` (default all).

    Integer and bool tensors must be equal (on ``where``); non-finite values must match exactly.
    """
    if got.shape != want.shape:
        raise AssertionError(f"{msg}: shapes {tuple(got.shape)} and {tuple(want.shape)} differ")
    if where is not None:
        mask = where.expand(got.shape) if where.dim() == got.dim() else where.reshape(
            where.shape + (1,) * (got.dim() - where.dim())).expand(got.shape)
        got, want = got[mask], want[mask]
    if not got.is_floating_point():
        assert torch.equal(got, want), f"{msg}: integer/bool values differ at {int((got != want).sum())} elements"
        return
    tol = rounding_tol(got.dtype, depth, magnitude(got, want) if scale is None else scale)
    torch.testing.assert_close(got, want, rtol=0, atol=tol, equal_nan=True,
                               msg=lambda m: f"{msg} (tolerance {tol:.3g} = {depth} ulps x scale): {m}")
