"""A pair's separation as one compiled pass (numba): S_m, D_m and the clipping mask from one read of the frames.

:func:`separate.separate` uses it for the pair a camera takes (both frames of one dtype, scale and black level,
C-contiguous) once :func:`load` has made it ready in the process; otherwise, and as the reference the tests hold
it to, the numpy passes. numpy needs four passes over the pixels for the same outputs (each subtraction casts
both frames in a buffered loop, and the mask is two comparisons and a reduction over the channels); this one
reads each frame once and writes each output once.

The arithmetic is numpy's, operation for operation, in float32 and without contraction, so the outputs equal
the numpy path's to the bit (``tests/nodes/test_separator_kernel.py``)::

    S_m = (float32(P) - float32(C)) * inv,   D_m = (float32(C) - black) * (2 inv),   inv = float32(1 / scale)
    saturated = any over the channels of (C >= white_C or P >= white_P)

with the white levels compared as numpy compares them (float32 for float32 frames, float64 for integers).
"""

from __future__ import annotations

import threading

import numpy as np

#: The frame dtypes compiled at install (what camera backends deliver); any other takes the numpy passes.
DTYPES = (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.float32))
_kernel = None
_lock = threading.Lock()


def _white(level: float, dtype: np.dtype):
    """The white level as numpy compares a frame of ``dtype`` with it: a Python float meets float32 pixels as
    float32 (NEP 50) and integer pixels as float64."""
    return np.float32(level) if dtype == np.float32 else np.float64(level)


def _call(kernel, cross: np.ndarray, parallel: np.ndarray, white_c: float, white_p: float, black: float,
          inv: np.float32) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    shape = cross.shape
    channels = shape[2] if cross.ndim == 3 else 1
    s_m, d_m = np.empty(shape, np.float32), np.empty(shape, np.float32)
    saturated = np.empty(shape[:2], np.uint8)
    views = []
    for a in (cross, parallel):  # read-only views: one compiled signature per dtype, whoever owns the buffer
        v = a.reshape(-1)
        v.flags.writeable = False
        views.append(v)
    kernel(views[0], views[1], channels, _white(white_c, cross.dtype), _white(white_p, cross.dtype),
           np.float32(black), inv, np.float32(2.0) * inv, s_m.reshape(-1), d_m.reshape(-1), saturated.reshape(-1))
    return s_m, d_m, saturated


def load() -> bool:
    """Make the kernel ready in this process for every dtype of :data:`DTYPES`; True if it had to be compiled.

    From numba's on-disk cache (``make install`` fills it) this takes ~1 s, most of it importing numba; an
    installation that never ran it compiles, ~2 s more, once. Until it is ready, :func:`pair` says None and the
    numpy passes run.
    """
    global _kernel
    with _lock:
        if _kernel is not None:
            return False
        from .fused_kernel import pair_kernel as kernel  # importing numba takes ~0.5 s: on first use

        for dtype in DTYPES:
            one = np.zeros((1, 1, 3), dtype)
            _call(kernel, one, one, 1.0, 1.0, 0.0, np.float32(1.0))
        _kernel = kernel
        return bool(kernel.stats.cache_misses)


def ready() -> bool:
    return _kernel is not None


def pair(cross: np.ndarray, parallel: np.ndarray, white_c: float, white_p: float, black: float,
         inv: np.float32) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(S_m, D_m, saturated uint8) of two frames sharing one scale and black level, or None where the kernel is
    not ready or does not apply (another dtype, the frames' dtypes differ, a strided frame)."""
    kernel = _kernel
    if kernel is None or cross.dtype != parallel.dtype or cross.dtype not in DTYPES or cross.ndim not in (2, 3) \
            or not (cross.flags.c_contiguous and parallel.flags.c_contiguous):
        return None
    return _call(kernel, cross, parallel, white_c, white_p, black, inv)


if __name__ == "__main__":
    load()
