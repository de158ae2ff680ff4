"""Shapes of the server's JSON answers (``/api/v1/openapi.json`` has the full schemas). Plain dicts at run time."""

from __future__ import annotations

from typing import Any, Dict, List, Optional, TypedDict

__all__ = ["DatasetInfo", "DatasetSummary", "Health"]


class _SummaryOptional(TypedDict, total=False):
    #: Units of the data values, where known (``HU``).
    units: str


class DatasetSummary(_SummaryOptional):
    """An entry of ``GET /api/v1/datasets``."""

    id: str
    name: str
    #: X, Y, Z voxels.
    dims: List[int]
    #: X, Y, Z in mm.
    spacing: List[float]
    #: The element type as supplied: u8, u16, i16, f32 (raw) and i8, i32, u32, f64 (files).
    dtype: str
    #: Data units of stored 0 and of the stored maximum.
    value_range: List[float]
    builtin: bool
    resident: bool


class _InfoOptional(DatasetSummary, total=False):
    default_transfer_function: Dict[str, Any]
    default_materials: Dict[str, Any]
    default_background: Any
    default_camera: Dict[str, Any]
    #: Files: ``RAS``, ``RAS (oblique, up to N° approximated)`` or ``file order``.
    orientation: str


class DatasetInfo(_InfoOptional):
    """``GET /api/v1/datasets/{id}`` and the answer to an upload."""

    #: u8 or u16.
    storage: str
    #: Smallest and largest value present, in data units.
    data_range: List[float]
    #: 256 bins over value_range.
    histogram: List[int]
    voxel_bytes: int


class Health(TypedDict, total=False):
    """``GET /health``."""

    status: str
    adapter: str
    backend: str
    #: hardware, software (lavapipe), cpu or none.
    adapter_kind: str
    warnings: List[str]
    cpu_fallback: bool
    gpu_available: bool
    #: The backend `renderer: auto` serves from (gpu or cpu), where the server reports it.
    auto_renderer: str
    datasets_resident: int
    datasets: Dict[str, int]
    gpu_memory_used_bytes: Optional[int]
    frame_cache: Dict[str, int]
    queue: Dict[str, int]
    uptime_s: int
