"""The arithmetic of a build: numpy's products, or a fixed order of IEEE operations that every CPU rounds alike.

A build's content is a function of its floating-point arithmetic. numpy hands a matrix product or a vector
length to its BLAS (OpenBLAS), and OpenBLAS picks its kernels by CPU: one kernel fuses a multiplication and an
addition into one rounding (FMA), another rounds them apart, another sums in another order. The last bit of an
impulse's angular velocity then depends on the CPU, and a chaotic push ends elsewhere (docs/dataset.md, "The
CPU"). The same holds for numpy's transcendental functions, which an AVX-512 CPU computes with other code.

Two modes, chosen per build (``BuildConfig.arithmetic``, recorded in the manifest):

* ``numpy``: numpy's own operations (``a @ b``, ``np.linalg.norm``, ``np.arccos``), exactly as the format-3
  reference build was made. The default, so that build keeps its dataset ID where its CPU builds it.
* ``fixed``: products and lengths as sums of elementwise products taken in index order, each multiplication and
  addition rounded on its own (numpy's elementwise ufuncs, which never fuse), square roots (correctly rounded
  everywhere), and transcendental functions from the C library one value at a time. No BLAS kernel and no SIMD
  width enters a result, so the build is the same on every CPU that runs pybullet's wheel.

The mode is a context (:func:`arithmetic`), entered around the work of one scene (``data.build.build_shard``) and
around a re-simulation of a dataset's push; code outside any context computes as ``numpy``.
"""

from __future__ import annotations

import contextlib
import contextvars
import math

import numpy as np

MODES = ("numpy", "fixed")
DEFAULT = "numpy"

_MODE: contextvars.ContextVar[str] = contextvars.ContextVar("forscene_arithmetic", default=DEFAULT)


def check_mode(mode: str, where: str = "arithmetic") -> str:
    """``mode`` if it is one of :data:`MODES`; ValueError naming ``where`` otherwise."""
    if mode not in MODES:
        raise ValueError(f"{where}: must be one of {', '.join(MODES)}, got {mode!r}")
    return mode


@contextlib.contextmanager
def arithmetic(mode: str):
    """Compute in ``mode`` inside the ``with`` block (this thread or task only)."""
    token = _MODE.set(check_mode(mode))
    try:
        yield
    finally:
        _MODE.reset(token)


def mode() -> str:
    """The mode in force here."""
    return _MODE.get()


def fixed() -> bool:
    return _MODE.get() == "fixed"


def _ordered_sum(terms):
    total = terms[0]
    for t in terms[1:]:
        total = total + t
    return total


def fixed_matmul(a, b) -> np.ndarray:
    """``a @ b`` as the sum over the shared index, in index order, of elementwise products (no BLAS, no FMA).

    ``a`` is (..., n, k) or (k,), ``b`` (k, m) or (k,), as for ``@`` with a 1- or 2-dimensional right operand."""
    a, b = np.asarray(a), np.asarray(b)
    if b.ndim not in (1, 2) or a.ndim < 1 or a.shape[-1] != b.shape[0]:
        raise ValueError(f"fixed_matmul: shapes {a.shape} and {b.shape} do not multiply")
    k = b.shape[0]
    if b.ndim == 1:  # (..., k) . (k,) -> (...)
        return _ordered_sum([a[..., i] * b[i] for i in range(k)])
    if a.ndim == 1:  # (k,) . (k, m) -> (m,)
        return _ordered_sum([a[i] * b[i] for i in range(k)])
    return _ordered_sum([a[..., :, i, None] * b[i] for i in range(k)])  # (..., n, k) . (k, m) -> (..., n, m)


def matmul(a, b) -> np.ndarray:
    """``a @ b`` in the mode in force."""
    return fixed_matmul(a, b) if fixed() else np.matmul(a, b)


def norm(v) -> float:
    """The Euclidean length of the vector ``v``, as a float."""
    if fixed():
        v = np.asarray(v, float)
        return math.sqrt(float(fixed_matmul(v, v)))
    return float(np.linalg.norm(v))


def row_norms(v) -> np.ndarray:
    """The Euclidean length of each row of ``v`` (..., k) -> (..., 1), as ``np.linalg.norm(v, axis=-1,
    keepdims=True)``."""
    if fixed():
        v = np.asarray(v, float)
        return np.sqrt(_ordered_sum([v[..., i] * v[..., i] for i in range(v.shape[-1])]))[..., None]
    return np.linalg.norm(v, axis=-1, keepdims=True)


def arccos_deg(x) -> np.ndarray:
    """Degrees of ``arccos`` of each element of ``x``."""
    if fixed():
        x = np.asarray(x, float)
        return np.array([math.degrees(math.acos(float(c))) for c in x.ravel()], float).reshape(x.shape)
    return np.degrees(np.arccos(x))
