"""A notebook viewer (anywidget): shows frames of a dataset and orbits on drag, with the web client's scheduling
(previews while dragging, a full PNG frame after, never a stale one; :mod:`spectravol.scheduling`).

Needs the ``widget`` extra (``pip install 'spectravol[widget]'``); ``import spectravol`` does not import this
module until :class:`Viewer` is used. Works in JupyterLab, Notebook 7, VS Code and Colab (anywidget's front ends).

    >>> from spectravol import Client, Viewer
    >>> Viewer(Client("http://127.0.0.1:8080"), "head", mode="spectral")   # the last expression of a cell shows it
"""

from __future__ import annotations

from importlib import resources
from typing import Any, List, Optional, Union

try:
    import anywidget
    import traitlets
except ImportError as e:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "spectravol's notebook widget needs the `widget` extra: pip install 'spectravol[widget]' "
        f"(missing: {e.name})"
    ) from e

from ._errors import SpectravolError
from .camera import Orbit
from .client import Client
from .image import RenderedImage
from .interactive import Frame, RenderLoop
from .scheduling import View

__all__ = ["Viewer"]

#: Degrees of orbit per pixel of drag (the web client's).
DEGREES_PER_PIXEL = 0.4


def _asset(name: str) -> str:
    return resources.files("spectravol").joinpath(name).read_text(encoding="utf-8")


class Viewer(anywidget.AnyWidget):
    """An interactive view of ``dataset`` on the server of ``client`` (a :class:`~spectravol.Client` or a URL).

    Drag to orbit, wheel to zoom, double-click to reset. The full frame is ``width`` x ``height`` pixels (also the
    size on screen). ``mode``, ``step``, ``bands`` and further render options (``transfer_function``,
    ``materials``, ``renderer``, ``dispersion_tolerance``, ``background``, ...) are as for
    :meth:`Client.render <spectravol.Client.render>`. The traits ``dataset``, ``mode``, ``step``, ``bands``,
    ``width``, ``height`` and the camera's ``azimuth``, ``elevation``, ``distance`` may be set from code; each change
    renders a full frame. ``image`` is the frame shown, ``frames`` the recent ones.
    """

    _esm = _asset("_viewer.js")
    _css = _asset("_viewer.css")

    # Synced with the front end.
    _frame = traitlets.Bytes(b"").tag(sync=True)
    _frame_format = traitlets.Unicode("png").tag(sync=True)
    width = traitlets.Int(512).tag(sync=True)
    height = traitlets.Int(512).tag(sync=True)
    status = traitlets.Unicode("").tag(sync=True)
    error = traitlets.Unicode("").tag(sync=True)

    # Python side only.
    dataset = traitlets.Unicode()
    mode = traitlets.Unicode("rgba")
    step = traitlets.Float(0.5)
    bands = traitlets.Int(None, allow_none=True)
    azimuth = traitlets.Float(30.0)
    elevation = traitlets.Float(20.0)
    distance = traitlets.Float(2.5)

    def __init__(
        self,
        client: Union[Client, str],
        dataset: str,
        *,
        width: int = 512,
        height: int = 512,
        mode: str = "rgba",
        step: float = 0.5,
        bands: Optional[int] = None,
        camera: Optional[Orbit] = None,
        **options: Any,
    ) -> None:
        cam = camera if camera is not None else Orbit()
        super().__init__(
            dataset=dataset,
            width=width,
            height=height,
            mode=mode,
            step=step,
            bands=bands,
            azimuth=cam.azimuth_deg,
            elevation=cam.elevation_deg,
            distance=cam.distance,
        )
        self._home = cam
        self._camera = cam
        self._options = dict(options)
        self.image: Optional[RenderedImage] = None
        if isinstance(client, Client):
            url, token, timeout, retry = client.url, client.token, client.timeout, client.retry
        else:
            url, token, timeout, retry = str(client), None, 60.0, None
        self._syncing_camera = False
        self._loop = RenderLoop(
            url, self._view(), self._show, self._show_error, token=token, timeout=timeout, retry=retry
        )
        self.on_msg(self._on_front_message)
        self.observe(self._settings_changed, names=["dataset", "mode", "step", "bands", "width", "height"])
        self.observe(self._camera_set, names=["azimuth", "elevation", "distance"])
        self._loop.request_full()

    # -- state ---------------------------------------------------------------------------------------------------

    @property
    def camera(self) -> Orbit:
        return self._camera

    @property
    def frames(self) -> List[Frame]:
        """Recent frames shown (at most 100), oldest first."""
        return list(self._loop.frames)

    @property
    def render_loop(self) -> RenderLoop:
        return self._loop

    def _view(self) -> View:
        return View(
            dataset=self.dataset,
            width=self.width,
            height=self.height,
            mode=self.mode,
            step=self.step,
            bands=self.bands,
            camera=self._camera,
            options=self._options,
        )

    def set_options(self, **options: Any) -> None:
        """Changes render options (``transfer_function=...``, ``materials=...``; ``None`` removes one)."""
        for k, v in options.items():
            if v is None:
                self._options.pop(k, None)
            else:
                self._options[k] = v
        self._loop.set_view(self._view())

    def wait_idle(self, timeout: Optional[float] = None) -> bool:
        """Waits until the last frame asked for has come (scripts and tests); False on timeout."""
        return self._loop.wait_idle(timeout)

    def close(self) -> None:
        self._loop.close()
        super().close()

    # -- events ----------------------------------------------------------------------------------------------------

    def _set_camera(self, camera: Orbit) -> None:
        self._camera = camera
        self._syncing_camera = True
        try:
            with self.hold_trait_notifications():
                self.azimuth = camera.azimuth_deg
                self.elevation = camera.elevation_deg
                self.distance = camera.distance
        finally:
            self._syncing_camera = False

    def _on_front_message(self, _widget: Any, content: Any, _buffers: Any) -> None:
        if not isinstance(content, dict):
            return
        kind = content.get("type")
        if kind == "drag":
            dx, dy = float(content.get("dx", 0)), float(content.get("dy", 0))
            self._set_camera(self._camera.rotated(-dx * DEGREES_PER_PIXEL, dy * DEGREES_PER_PIXEL))
            self._loop.move(self._camera)
        elif kind == "zoom":
            self._set_camera(self._camera.zoomed(float(content.get("factor", 1.0))))
            self._loop.move(self._camera)
        elif kind == "end":
            self._loop.end_interaction()
        elif kind == "reset":
            self._set_camera(self._home)
            self._loop.move(self._camera)
            self._loop.end_interaction()

    def _settings_changed(self, _change: Any) -> None:
        self._loop.set_view(self._view())

    def _camera_set(self, _change: Any) -> None:
        if self._syncing_camera:
            return
        self._camera = Orbit(
            azimuth_deg=self.azimuth,
            elevation_deg=self.elevation,
            distance=self.distance,
            target=self._camera.target,
            fov_deg=self._camera.fov_deg,
            orthographic=self._camera.orthographic,
        )
        self._loop.set_view(self._view())

    # -- from the render loop's thread -----------------------------------------------------------------------------

    def _show(self, frame: Frame) -> None:
        img = frame.image
        t = f"{img.render_time_ms:.1f} ms" if img.render_time_ms is not None else "cached"
        with self.hold_sync():
            self._frame_format = img.format
            self._frame = img.data
            self.status = (
                f"#{frame.seq} {frame.quality} {frame.request.width}\u00d7{frame.request.height} "
                f"step {frame.request.step:g} \u00b7 {t} \u00b7 {img.renderer}"
            )
            self.error = ""
        self.image = img

    def _show_error(self, err: SpectravolError) -> None:
        self.error = f"{err} (showing the last good frame)" if self.image is not None else str(err)
