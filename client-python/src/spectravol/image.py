"""A rendered frame as the server sent it, with what its headers say about it."""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Dict, Mapping, Optional, Union

import numpy as np

if TYPE_CHECKING:  # pillow is a dependency, but importing it is left to the methods that need it
    from PIL import Image as PILImage

__all__ = ["RenderedImage"]

_FORMATS = {"image/png": "png", "image/jpeg": "jpeg", "image/webp": "webp"}


def _float_header(headers: Mapping[str, str], name: str) -> Optional[float]:
    v = headers.get(name)
    if v is None:
        return None
    try:
        return float(v)
    except ValueError:
        return None


@dataclass(frozen=True)
class RenderedImage:
    """One frame: the encoded bytes (``data``, in ``format`` ``png``, ``jpeg`` or ``webp``) and the response's
    metadata. ``settings`` is the parsed ``X-Settings`` header, the settings the server used (``mode``, ``bands``,
    ``step``, ``renderer`` ``gpu``/``cpu``, ``width``, ``height``, ``format``, and per mode ``km_sampling``,
    ``km_composition``, ``dispersion_tolerance``, ``quality``); ``renderer`` is the ``X-Renderer`` header (the GPU
    adapter's name, or ``cpu``). ``render_time_ms`` and ``encode_time_ms`` are the server's times (of the first
    render for a frame served from the server's cache, ``cache == "hit"``)."""

    data: bytes
    content_type: str
    render_time_ms: Optional[float] = None
    encode_time_ms: Optional[float] = None
    renderer: str = ""
    settings: Dict[str, Any] = field(default_factory=dict)
    cache: Optional[str] = None
    etag: Optional[str] = None
    headers: Mapping[str, str] = field(default_factory=dict, repr=False)

    @classmethod
    def from_response(cls, content: bytes, headers: Mapping[str, str]) -> "RenderedImage":
        raw = headers.get("x-settings")
        settings: Dict[str, Any] = {}
        if raw:
            try:
                parsed = json.loads(raw)
                if isinstance(parsed, dict):
                    settings = parsed
            except ValueError:
                pass
        return cls(
            data=content,
            content_type=headers.get("content-type", "application/octet-stream").split(";")[0].strip(),
            render_time_ms=_float_header(headers, "x-render-time-ms"),
            encode_time_ms=_float_header(headers, "x-encode-time-ms"),
            renderer=headers.get("x-renderer", ""),
            settings=settings,
            cache=headers.get("x-cache"),
            etag=headers.get("etag"),
            headers=dict(headers),
        )

    @property
    def format(self) -> str:
        """``png``, ``jpeg`` or ``webp`` (from the Content-Type)."""
        return _FORMATS.get(self.content_type, self.content_type)

    @property
    def width(self) -> int:
        w = self.settings.get("width")
        return int(w) if w is not None else self.to_pil().width

    @property
    def height(self) -> int:
        h = self.settings.get("height")
        return int(h) if h is not None else self.to_pil().height

    def to_pil(self) -> "PILImage.Image":
        """The decoded frame as a PIL image (mode ``RGB``; the server encodes sRGB)."""
        from PIL import Image

        img = Image.open(io.BytesIO(self.data))
        img.load()
        return img

    def to_numpy(self) -> "np.ndarray[Any, np.dtype[np.uint8]]":
        """The decoded frame as a ``(height, width, 3)`` uint8 array, row 0 at the top."""
        img = self.to_pil()
        if img.mode != "RGB":
            img = img.convert("RGB")
        return np.asarray(img, dtype=np.uint8)

    def save(self, path: Union[str, "os.PathLike[str]"]) -> None:
        """Writes the encoded bytes as they came (no re-encoding)."""
        with open(path, "wb") as f:
            f.write(self.data)

    # Jupyter shows the frame when it is the value of a cell.
    def _repr_png_(self) -> Optional[bytes]:
        return self.data if self.format == "png" else None

    def _repr_jpeg_(self) -> Optional[bytes]:
        return self.data if self.format == "jpeg" else None

    def __repr__(self) -> str:
        size = f"{self.settings.get('width', '?')}x{self.settings.get('height', '?')}"
        t = f"{self.render_time_ms:.1f} ms" if self.render_time_ms is not None else "?"
        return (
            f"RenderedImage({self.format} {size}, {len(self.data)} bytes, {t}, renderer={self.renderer!r}, "
            f"cache={self.cache!r})"
        )
