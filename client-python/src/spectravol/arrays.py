"""numpy volumes as the server's raw uploads.

The server's raw format is ``dims = X,Y,Z`` voxels with **x fastest**, then y, then z (``POST /api/v1/datasets``,
"raw voxels (x fastest)"). A C-order numpy array indexed ``[z, y, x]`` (shape ``(nz, ny, nx)``) has exactly that
memory layout, so that is the default axis order (``axes="zyx"``): ``array[k, j, i]`` is the voxel at x = i,
y = j, z = k. Arrays indexed otherwise say so with ``axes``: nibabel's ``get_fdata()`` is indexed ``[x, y, z]``
(``axes="xyz"``). The memory layout of the array (C or Fortran order, strided or reversed views) does not matter:
the voxels are put into the server's order before they are sent.

The server takes ``u8``, ``u16``, ``i16`` and ``f32``, little or big endian. Other numpy dtypes are converted
without losing values where that is possible (bool and int8 widen; wider integers go to the smallest of u8, u16,
i16 that holds their actual range, else to f32; float16 widens and float64 narrows to f32) and refused otherwise
(complex, object, strings, dates). The server keeps u8/u16/i16 as they are and maps f32 linearly onto 16 bits
between its min and max, so narrowing float64 to f32 loses nothing the server would keep.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Any, Dict, Iterator, Optional, Sequence, Tuple, Union

import numpy as np

__all__ = ["SERVER_DTYPES", "RawVolume", "prepare_raw", "spacing_xyz"]

#: The raw dtypes the server accepts, by the server's name.
SERVER_DTYPES: Dict[str, "np.dtype[Any]"] = {
    "u8": np.dtype(np.uint8),
    "u16": np.dtype(np.uint16),
    "i16": np.dtype(np.int16),
    "f32": np.dtype(np.float32),
}

_RANGES = {"u8": (0, 255), "u16": (0, 65535), "i16": (-32768, 32767)}

CHUNK_BYTES = 1 << 20


@dataclass(frozen=True)
class RawVolume:
    """Voxels ready to send: C-contiguous ``[z, y, x]`` in one of the server's dtypes, in ``endian`` byte order."""

    data: np.ndarray
    dtype: str
    endian: str

    @property
    def dims(self) -> Tuple[int, int, int]:
        """(X, Y, Z) voxels, as the server's ``dims``."""
        nz, ny, nx = self.data.shape
        return (int(nx), int(ny), int(nz))

    @property
    def nbytes(self) -> int:
        return int(self.data.nbytes)

    def chunks(self, size: int = CHUNK_BYTES) -> Iterator[bytes]:
        """The body in pieces of at most ``size`` bytes (no copy of the whole volume is made)."""
        flat = self.data.reshape(-1).view(np.uint8).data
        for start in range(0, len(flat), size):
            yield flat[start : start + size].tobytes()


def _parse_axes(axes: str) -> Tuple[int, int, int]:
    a = axes.lower()
    if sorted(a) != ["x", "y", "z"]:
        raise ValueError(f"axes must name the array's axes as a permutation of 'xyz' (e.g. 'zyx'), got {axes!r}")
    return (a.index("z"), a.index("y"), a.index("x"))


def _endian(dt: np.dtype) -> str:
    order = dt.byteorder
    if order == ">":
        return "big"
    if order == "<" or order == "|":
        return "little"
    return sys.byteorder  # "=": native


def _value_range(a: np.ndarray) -> Tuple[Any, Any]:
    return a.min(), a.max()


def _auto_target(a: np.ndarray) -> str:
    """The server dtype for an array of another dtype, chosen so that no value changes where that is possible."""
    kind, size = a.dtype.kind, a.dtype.itemsize
    if kind == "b":
        return "u8"
    if kind in "iu":
        lo, hi = _value_range(a)
        for name in ("u8", "u16", "i16"):
            rlo, rhi = _RANGES[name]
            if int(lo) >= rlo and int(hi) <= rhi:
                return name
        return "f32"
    if kind == "f":
        return "f32"
    raise TypeError(
        f"cannot upload an array of dtype {a.dtype}: the server takes numbers "
        "(u8, u16, i16, f32; other integer, float and bool arrays are converted)"
    )


def _convert(a: np.ndarray, target: str) -> np.ndarray:
    """``a`` as ``target``, refusing conversions that would change values (integer targets) or overflow (f32)."""
    want = SERVER_DTYPES[target]
    if a.dtype.kind == want.kind and a.dtype.itemsize == want.itemsize:
        return a  # the same type, perhaps in the other byte order: sent as it is, with `endian`
    kind = a.dtype.kind
    if kind not in "biuf":
        raise TypeError(f"cannot upload an array of dtype {a.dtype} as {target}")
    if target == "f32":
        if kind == "f" and a.dtype.itemsize > 4:
            finite_in = np.isfinite(a)
            with np.errstate(over="ignore", invalid="ignore"):
                out = a.astype(np.float32)
            if np.any(finite_in & ~np.isfinite(out)):
                raise ValueError(
                    f"values of this {a.dtype} array are beyond float32's range (+-3.4e38); scale them first"
                )
            return out
        return a.astype(np.float32)
    lo_ok, hi_ok = _RANGES[target]
    if a.size:
        if kind == "f":
            if not np.all(np.isfinite(a)) or not np.all(np.equal(np.mod(a, 1), 0)):
                raise ValueError(f"dtype={target!r} needs whole numbers; this {a.dtype} array has fractions or NaN/inf")
        lo, hi = _value_range(a)
        if lo < lo_ok or hi > hi_ok:
            raise ValueError(
                f"values {lo}..{hi} do not fit dtype={target!r} ({lo_ok}..{hi_ok}); "
                "leave dtype=None to let the client pick, or rescale"
            )
    converted: np.ndarray = a.astype(want)
    return converted


def prepare_raw(array: Any, axes: str = "zyx", dtype: Optional[str] = None) -> RawVolume:
    """Puts a 3-D array into the server's raw layout.

    ``axes`` names the array's axes in order (default ``"zyx"``: ``array[z, y, x]``); ``dtype`` forces one of the
    server's dtypes (``"u8"``, ``"u16"``, ``"i16"``, ``"f32"``; values must fit), else it is chosen from the
    array's dtype as the module docs say.
    """
    a = np.asarray(array)
    if a.ndim != 3:
        raise ValueError(f"a volume needs 3 axes, got an array of shape {a.shape}")
    if a.size == 0:
        raise ValueError(f"a volume needs at least one voxel, got shape {a.shape}")
    if dtype is not None and dtype not in SERVER_DTYPES:
        raise ValueError(f"dtype must be one of {sorted(SERVER_DTYPES)} or None, got {dtype!r}")
    a = a.transpose(_parse_axes(axes))
    target = dtype if dtype is not None else None
    if target is None:
        for name, dt in SERVER_DTYPES.items():
            if a.dtype.kind == dt.kind and a.dtype.itemsize == dt.itemsize:
                target = name
                break
        else:
            target = _auto_target(a)
    a = _convert(a, target)
    # One copy at most: into C order after the transpose (a no-op for a C-ordered [z, y, x] array).
    a = np.ascontiguousarray(a)
    return RawVolume(data=a, dtype=target, endian=_endian(a.dtype))


def spacing_xyz(spacing: Union[float, Sequence[float]]) -> Tuple[float, float, float]:
    """Voxel spacing in mm as (x, y, z): one number for isotropic voxels, else three in x, y, z order (whatever the
    array's ``axes``: this is the order nibabel's ``header.get_zooms()[:3]`` and SimpleITK's ``GetSpacing()``
    use)."""
    if isinstance(spacing, (int, float, np.integer, np.floating)):
        s = float(spacing)
        values: Tuple[float, ...] = (s, s, s)
    else:
        values = tuple(float(v) for v in spacing)
    if len(values) != 3:
        raise ValueError(f"spacing needs 1 or 3 values (x, y, z in mm), got {len(values)}")
    return (values[0], values[1], values[2])
