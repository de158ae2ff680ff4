"""Python client of spectravol, the spectral volume rendering service.

    >>> import numpy as np, spectravol
    >>> with spectravol.Client("http://127.0.0.1:8080") as sv:
    ...     ds = sv.upload(np.random.rand(32, 48, 64).astype(np.float32), spacing=(1, 1, 2))  # [z, y, x]
    ...     img = sv.render(ds, mode="spectral", camera=spectravol.Orbit(azimuth_deg=45))
    ...     img.to_pil().save("frame.png")

The notebook widget :class:`Viewer` needs the ``widget`` extra and is imported on first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ._errors import SpectravolError
from ._http import RetryPolicy
from .camera import LookAt, Orbit
from .client import Client, render_body
from .image import RenderedImage
from .types import DatasetInfo, DatasetSummary, Health

if TYPE_CHECKING:
    from .widget import Viewer

__version__ = "0.1.0"

__all__ = [
    "Client",
    "DatasetInfo",
    "DatasetSummary",
    "Health",
    "LookAt",
    "Orbit",
    "RenderedImage",
    "RetryPolicy",
    "SpectravolError",
    "Viewer",
    "render_body",
]


def __getattr__(name: str) -> Any:
    # The widget (and with it anywidget, ipywidgets) is imported only when asked for.
    if name == "Viewer":
        from .widget import Viewer

        return Viewer
    raise AttributeError(f"module 'spectravol' has no attribute {name!r}")
