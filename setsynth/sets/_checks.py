"""Shared argument checks for the set types."""
from __future__ import annotations

import numpy as np

from ..errors import GeometryError


def as_matrix(value, name: str, *, rows: int | None = None, cols: int | None = None) -> np.ndarray:
    """A finite 2-D float array, or a GeometryError naming ``name`` and the shapes."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"{name} must be a numeric matrix ({exc})") from None
    if arr.ndim != 2:
        raise GeometryError(f"{name} must be 2-D, got shape {arr.shape}")
    if rows is not None and arr.shape[0] != rows:
        raise GeometryError(f"{name} must have {rows} rows, got shape {arr.shape}")
    if cols is not None and arr.shape[1] != cols:
        raise GeometryError(f"{name} must have {cols} columns, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"{name} has non-finite entries (NaN or inf)")
    return arr


def as_vector(value, name: str, *, size: int | None = None) -> np.ndarray:
    """A finite 1-D float array, or a GeometryError naming ``name`` and the shapes."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"{name} must be a numeric vector ({exc})") from None
    if arr.ndim != 1:
        raise GeometryError(f"{name} must be 1-D, got shape {arr.shape}")
    if size is not None and arr.shape[0] != size:
        raise GeometryError(f"{name} must have length {size}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"{name} has non-finite entries (NaN or inf)")
    return arr


def frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.ascontiguousarray(arr)
    arr.setflags(write=False)
    return arr
