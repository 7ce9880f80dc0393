"""Shape guards for arrays crossing module and plugin boundaries."""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .errors import ShapeError


def check_shape(array, dims: Sequence[int | str], name: str, dtype=np.float64) -> np.ndarray:
    """Return ``array`` as an ndarray of ``dtype`` after checking its shape.

    ``dims`` names each axis: an int must match exactly, a string (e.g.
    ``"N"``) matches any length. ``check_shape(p, ["N", 3], "points_world")``.
    Pass ``dtype=None`` to keep the array's own dtype.
    """
    arr = np.asarray(array) if dtype is None else np.asarray(array, dtype=dtype)
    if arr.ndim != len(dims):
        raise ShapeError(f"{name}: expected shape {_fmt(dims)}, got {arr.shape}")
    for axis, (want, got) in enumerate(zip(dims, arr.shape)):
        if isinstance(want, int) and want != got:
            raise ShapeError(f"{name}: axis {axis} must be {want}, got shape {arr.shape}")
    return arr


def check_same_length(name_a: str, a: np.ndarray, name_b: str, b: np.ndarray) -> None:
    if len(a) != len(b):
        raise ShapeError(f"{name_b}: length {len(b)} does not match {name_a} length {len(a)}")


def _fmt(dims) -> str:
    return "(" + ", ".join(str(d) for d in dims) + ")"
