"""Authored values checked before use: a mistyped attribute (``string points = "hello"``)
becomes one clear line naming the file, the prim and the attribute."""

from __future__ import annotations

import math

import numpy as np

from ..errors import UsdradError


def _type(value) -> str:
    return type(value).__name__


def array_of(value, dtype, what: str, file: str, prim: str, width: int | None = None) -> np.ndarray:
    """``value`` as a numpy array of ``dtype`` (rows of ``width``), or UsdradError."""
    if isinstance(value, (str, bytes)) or np.ndim(value) == 0 and value is not None:
        raise UsdradError(f"{what} must be an array, got {_type(value)} {str(value)[:40]!r}",
                          file=file, prim=prim)
    try:
        a = np.array(value, dtype=dtype)
        if width is not None:
            if a.size % width or (a.ndim > 1 and a.shape[-1] != width):
                raise ValueError
            a = a.reshape(-1, width)
        elif a.ndim != 1:
            raise ValueError
    except (ValueError, TypeError, OverflowError):
        if width:
            want = f"{width}-vectors"
        else:
            want = "integers" if np.dtype(dtype).kind == "i" else "numbers"
        raise UsdradError(f"{what} must be an array of {want}, got {_type(value)}",
                          file=file, prim=prim) from None
    return a


def number(value, what: str, file: str, prim: str) -> float:
    """A finite real number, or UsdradError naming the attribute."""
    try:
        if isinstance(value, (str, bytes, bool)):
            raise TypeError
        x = float(value)
    except (TypeError, ValueError, OverflowError):
        raise UsdradError(f"{what} must be a number, got {_type(value)} {str(value)[:40]!r}",
                          file=file, prim=prim) from None
    if not math.isfinite(x):
        raise UsdradError(f"{what} is {x}; it must be finite", file=file, prim=prim)
    return x
