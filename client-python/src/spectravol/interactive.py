"""Runs a :class:`~spectravol.scheduling.FrameScheduler` against a server: requests go out on a background thread
with its own asyncio loop, so that a request in flight can be aborted (its connection closed, which stops the frame
on the server too) when the camera moves on. Needs only httpx; the notebook widget (:mod:`spectravol.widget`) is
built on it, and scripts can drive it directly."""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any, Callable, Dict, List, Optional

import httpx

from ._errors import SpectravolError
from ._http import RetryPolicy, error_from_response, transport_error
from .camera import Orbit
from .image import RenderedImage
from .scheduling import CostModel, FrameRequest, FrameScheduler, Quality, Send, Ticket, View, frame_request

__all__ = ["Frame", "RenderLoop"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Frame:
    """A frame that was shown: its request's sequence number and quality, the request, the camera and the image."""

    seq: int
    quality: Quality
    request: FrameRequest
    camera: Orbit
    image: RenderedImage
    shown_at: float  # time.monotonic()


class RenderLoop:
    """Shows frames of a changing :class:`~spectravol.scheduling.View` with the web client's scheduling.

    ``on_frame(frame)`` is called (on the loop's thread) for each frame to show, newest request only, in the
    order of their sequence numbers; ``on_error(error)`` for a failed newest request (the last good frame stays
    up). Change the view with :meth:`move` (during an interaction: previews), :meth:`end_interaction` (a full
    frame), :meth:`set_view` (a settings change: aborts what is in flight, asks for a full frame). All methods are
    thread-safe. 503 answers are retried after ``Retry-After`` (within ``retry``'s bounds), and superseded while
    they wait like any request in flight.
    """

    def __init__(
        self,
        url: str,
        view: View,
        on_frame: Callable[[Frame], None],
        on_error: Optional[Callable[[SpectravolError], None]] = None,
        *,
        token: Optional[str] = None,
        timeout: float = 60.0,
        retry: Optional[RetryPolicy] = None,
        transport: Optional[httpx.AsyncBaseTransport] = None,
    ) -> None:
        self.url = url.rstrip("/")
        self.scheduler = FrameScheduler()
        self.costs = CostModel()
        self.retry = retry if retry is not None else RetryPolicy()
        self.frames: List[Frame] = []  # recent shown frames, at most 100
        self._view = view
        self._on_frame = on_frame
        self._on_error = on_error
        self._tasks: Dict[int, "asyncio.Task[None]"] = {}
        self._idle = threading.Event()
        self._idle.set()
        self._closed = False
        headers = {"user-agent": "spectravol-python"}
        if token is not None:
            headers["authorization"] = f"Bearer {token}"
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._run_loop, name="spectravol-render-loop", daemon=True)
        self._thread.start()
        self._http: httpx.AsyncClient = self._call(
            lambda: httpx.AsyncClient(base_url=self.url, headers=headers, timeout=timeout, transport=transport)
        ).result()

    # -- the loop thread ---------------------------------------------------------------------------------------

    def _run_loop(self) -> None:
        asyncio.set_event_loop(self._loop)
        self._loop.run_forever()

    def _call(self, fn: Callable[[], Any]) -> "Future[Any]":
        """Runs ``fn`` on the loop's thread; the future has its result."""
        fut: "Future[Any]" = Future()

        def run() -> None:
            try:
                fut.set_result(fn())
            except BaseException as e:  # noqa: BLE001 - handed to the caller
                fut.set_exception(e)

        self._loop.call_soon_threadsafe(run)
        return fut

    def _dispatch(self, send: Optional[Send]) -> None:
        if send is None:
            self._update_idle()
            return
        aborted: Optional["asyncio.Task[None]"] = None
        if send.cancel is not None:
            aborted = self._tasks.pop(send.cancel.seq, None)
            if aborted is not None:
                aborted.cancel()
        req = frame_request(self._view, send.ticket.quality, self.costs)
        camera = self._view.camera
        self._idle.clear()
        self._tasks[send.ticket.seq] = self._loop.create_task(self._fetch(send.ticket, req, camera, aborted))

    def _update_idle(self) -> None:
        if self.scheduler.idle:
            self._idle.set()
        else:
            self._idle.clear()

    async def _fetch(
        self, ticket: Ticket, req: FrameRequest, camera: Orbit, aborted: Optional["asyncio.Task[None]"]
    ) -> None:
        image: Optional[RenderedImage] = None
        error: Optional[SpectravolError] = None
        sent_at = time.monotonic()
        try:
            if aborted is not None:
                # One request in flight, strictly: the aborted one first closes its connection.
                await asyncio.wait([aborted])
            sent_at = time.monotonic()
            image = await self._render(req)
        except asyncio.CancelledError:
            # Aborted: the scheduler has moved on (and the closed connection stops the frame on the server).
            self._tasks.pop(ticket.seq, None)
            return
        except SpectravolError as e:
            error = e
        except Exception as e:  # noqa: BLE001 - e.g. an undecodable body: shown as the error
            error = SpectravolError(None, "client_error", f"{type(e).__name__}: {e}")
        self._tasks.pop(ticket.seq, None)
        outcome = self.scheduler.finished(ticket, image is not None, None if error is None else str(error))
        if outcome.show and image is not None:
            if image.cache != "hit":
                self.costs.record(
                    req.key, req.units, image.render_time_ms, (time.monotonic() - sent_at) * 1e3
                )
            frame = Frame(ticket.seq, ticket.quality, req, camera, image, time.monotonic())
            self.frames.append(frame)
            del self.frames[:-100]
            self._callback(self._on_frame, frame)
        elif outcome.current and error is not None and self._on_error is not None:
            self._callback(self._on_error, error)
        self._dispatch(outcome.send)

    @staticmethod
    def _callback(fn: Callable[[Any], None], arg: Any) -> None:
        # A failing callback must not stop the scheduling: log it and go on.
        try:
            fn(arg)
        except Exception:  # noqa: BLE001
            log.exception("spectravol render loop: callback failed")

    async def _render(self, req: FrameRequest) -> RenderedImage:
        waited = 0.0
        retries = 0
        while True:
            try:
                resp = await self._http.post("/api/v1/render", json=req.body)
            except httpx.HTTPError as e:
                raise transport_error(e, f"POST {self.url}/api/v1/render") from e
            if resp.status_code < 400:
                return RenderedImage.from_response(resp.content, resp.headers)
            err = error_from_response(resp, attempts=retries + 1)
            wait = self.retry.delay(err, retries, waited)
            if wait is None:
                raise err
            await asyncio.sleep(wait)
            waited += wait
            retries += 1

    # -- the caller's side ---------------------------------------------------------------------------------------

    @property
    def view(self) -> View:
        return self._view

    def _event(self, update: Optional[Callable[[], None]], event: Callable[[], Optional[Send]]) -> None:
        if self._closed:
            raise RuntimeError("the render loop is closed")

        def run() -> None:
            if update is not None:
                update()
            self._dispatch(event())

        self._idle.clear()
        self._call(run)

    def move(self, camera: Orbit) -> None:
        """The camera moved during an interaction: a preview (coalesced with others while one is in flight)."""
        self._event(lambda: self._set(camera=camera), self.scheduler.moved)

    def end_interaction(self, camera: Optional[Orbit] = None) -> None:
        """The interaction ended: a full frame."""
        self._event(None if camera is None else (lambda: self._set(camera=camera)), self.scheduler.end_interaction)

    def set_view(self, view: View) -> None:
        """New settings (or a camera set from code): aborts the request in flight and asks for a full frame."""
        self._event(lambda: self._set(view=view), self.scheduler.settings_changed)

    def request_full(self) -> None:
        """A full frame of the current view (e.g. the first one), coalesced like any request."""
        self._event(None, lambda: self.scheduler.request("full"))

    def _set(self, view: Optional[View] = None, camera: Optional[Orbit] = None) -> None:
        if view is not None:
            self._view = view
        if camera is not None:
            self._view = self._view.with_camera(camera)

    def wait_idle(self, timeout: Optional[float] = None) -> bool:
        """Waits until nothing is in flight or pending (the last frame asked for has come); False on timeout."""
        return self._idle.wait(timeout)

    def close(self) -> None:
        """Aborts what is in flight and stops the thread."""
        if self._closed:
            return
        self._closed = True

        async def shutdown() -> None:
            for task in list(self._tasks.values()):
                task.cancel()
            await self._http.aclose()

        try:
            asyncio.run_coroutine_threadsafe(shutdown(), self._loop).result(timeout=5)
        except Exception:  # noqa: BLE001 - closing anyway
            pass
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=5)
        if not self._thread.is_alive():
            self._loop.close()
        self._idle.set()

    def __enter__(self) -> "RenderLoop":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
