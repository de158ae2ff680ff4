"""The render loop and the notebook widget: previews while the camera moves, a full frame after, one request in
flight, aborted full frames, never a stale frame. Against a scripted server (slow full frames on cue) and the real
one."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from typing import Any, List

import httpx
import numpy as np

import spectravol
from spectravol import Orbit
from spectravol.interactive import Frame, RenderLoop
from spectravol.scheduling import View
from stub import Answer, Seen, image_answer, render_size, serve


class CountingTransport(httpx.AsyncHTTPTransport):
    """Counts requests and how many are in flight at once (an aborted one leaves when its task is cancelled)."""

    def __init__(self) -> None:
        super().__init__()
        self.current = 0
        self.most = 0
        self.requests = 0
        self.lock = threading.Lock()

    async def handle_async_request(self, request: httpx.Request) -> httpx.Response:
        with self.lock:
            self.current += 1
            self.requests += 1
            self.most = max(self.most, self.current)
        try:
            resp = await super().handle_async_request(request)
            await resp.aread()
            return resp
        finally:
            with self.lock:
                self.current -= 1


def check_order(frames: List[Frame]) -> None:
    seqs = [f.seq for f in frames]
    assert seqs == sorted(set(seqs)), f"frames shown out of order or twice: {seqs}"


def test_a_preview_aborts_a_slow_full_frame() -> None:
    def respond(seen: Seen) -> Answer:
        w, h, fmt = render_size(seen)
        return image_answer(w, h, fmt, delay=1.5 if fmt == "png" and len(stub.seen) == 1 else 0.05)

    frames: List[Frame] = []
    with serve(respond) as stub:
        transport = CountingTransport()
        with RenderLoop(stub.url, View("x", width=64, height=48), frames.append, transport=transport) as loop:
            loop.request_full()
            time.sleep(0.3)  # the full frame is at the server now
            moved_at = time.monotonic()
            loop.move(Orbit(azimuth_deg=50))
            loop.end_interaction()
            assert loop.wait_idle(10)
        assert transport.most == 1
    assert [s.body.count(b'"jpeg"') for s in stub.seen] == [0, 1, 0]
    check_order(frames)
    assert [f.quality for f in frames] == ["preview", "full"], "the aborted first frame is never shown"
    assert frames[0].seq == 2 and frames[1].seq == 3
    # The preview did not wait behind the aborted full frame.
    assert frames[0].shown_at - moved_at < 1.0
    assert frames[0].image.format == "jpeg" and (frames[0].request.width, frames[0].request.height) == (32, 24)
    assert frames[1].image.format == "png" and frames[1].camera.azimuth_deg == 50


def test_503_in_the_loop_is_retried() -> None:
    from stub import error

    def respond(seen: Seen) -> Answer:
        if len(stub.seen) == 1:
            return error(503, "queue_full", retry_after="0.1")
        w, h, fmt = render_size(seen)
        return image_answer(w, h, fmt)

    frames: List[Frame] = []
    errors: List[Any] = []
    with serve(respond) as stub:
        with RenderLoop(stub.url, View("x", width=16, height=16), frames.append, errors.append) as loop:
            loop.request_full()
            assert loop.wait_idle(10)
    assert len(stub.seen) == 2 and len(frames) == 1 and not errors


def test_errors_leave_the_last_good_frame() -> None:
    def respond(seen: Seen) -> Answer:
        from stub import error

        if len(stub.seen) == 2:
            return error(422, "out_of_range", "bad step")
        w, h, fmt = render_size(seen)
        return image_answer(w, h, fmt)

    frames: List[Frame] = []
    errors: List[spectravol.SpectravolError] = []
    with serve(respond) as stub:
        with RenderLoop(stub.url, View("x", width=16, height=16), frames.append, errors.append) as loop:
            loop.request_full()
            assert loop.wait_idle(10)
            loop.set_view(View("x", width=16, height=16, step=99))
            assert loop.wait_idle(10)
            assert loop.scheduler.error is not None
    assert len(frames) == 1 and [e.code for e in errors] == ["out_of_range"]


def test_the_loop_against_the_server(client: spectravol.Client) -> None:
    frames: List[Frame] = []
    transport = CountingTransport()
    view = View("cube", width=64, height=64, mode="spectral", bands=4, options={"renderer": "cpu"})
    with RenderLoop(client.url, view, frames.append, transport=transport) as loop:
        loop.request_full()
        assert loop.wait_idle(60)
        assert [f.quality for f in frames] == ["full"]
        for i in range(12):
            loop.move(Orbit(azimuth_deg=30 + 5 * i))
        loop.end_interaction()
        assert loop.wait_idle(60)
    check_order(frames)
    assert transport.most == 1
    # The first move's preview goes out; the other moves and the end wait behind it as one full follow-up.
    assert transport.requests <= 5, "moves while a request was in flight were coalesced"
    last = frames[-1]
    assert last.quality == "full" and last.image.format == "png"
    assert last.image.to_numpy().shape == (64, 64, 3)
    assert last.camera.azimuth_deg == 30 + 5 * 11, "the last frame shows the last camera"
    previews = [f for f in frames if f.quality == "preview"]
    assert previews, "previews were shown while moving"
    for p in previews:
        assert p.image.format == "jpeg" and p.image.settings["quality"] == 50
        assert p.image.settings["width"] <= 32 and p.image.settings["step"] >= 1.0
        assert p.image.settings["bands"] == 4


def test_importing_the_package_does_not_import_the_widget() -> None:
    code = "import spectravol, sys; assert 'anywidget' not in sys.modules and 'ipywidgets' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_the_viewer_widget(client: spectravol.Client) -> None:
    from spectravol import Viewer

    w = Viewer(client, "cube", width=48, height=40, mode="spectral", bands=4, renderer="cpu")
    try:
        assert w.wait_idle(60)
        assert w._frame.startswith(b"\x89PNG") and w._frame_format == "png"
        assert "full" in w.status and w.error == ""
        assert w.image is not None and w.image.to_numpy().shape == (40, 48, 3)

        # A drag from the front end: three moves of 10 px to the right, then the pointer goes up.
        for _ in range(3):
            w._on_front_message(w, {"type": "drag", "dx": 10, "dy": -5}, [])
        w._on_front_message(w, {"type": "end"}, [])
        assert w.wait_idle(60)
        assert np.isclose(w.azimuth, 30 - 3 * 4) and np.isclose(w.elevation, 20 - 3 * 2)
        assert w.frames[-1].quality == "full" and w._frame_format == "png"
        assert any(f.quality == "preview" for f in w.frames)
        check_order(w.frames)

        # Wheel zoom.
        w._on_front_message(w, {"type": "zoom", "factor": 1.25}, [])
        w._on_front_message(w, {"type": "end"}, [])
        assert w.wait_idle(60)
        assert np.isclose(w.distance, 2.5 * 1.25) and w.frames[-1].camera.distance == w.distance

        # From code: a camera trait, then a setting.
        w.azimuth = 90
        assert w.wait_idle(60)
        assert w.frames[-1].camera.azimuth_deg == 90 and w.frames[-1].quality == "full"
        w.mode = "rgba"
        assert w.wait_idle(60)
        assert w.image.settings["mode"] == "rgba"

        # Double-click: home.
        w._on_front_message(w, {"type": "reset"}, [])
        assert w.wait_idle(60)
        assert (w.azimuth, w.elevation, w.distance) == (30, 20, 2.5)

        # An error keeps the last good frame up and says so.
        shown = w._frame
        w.dataset = "no-such-dataset"
        assert w.wait_idle(60)
        assert "dataset_not_found" in w.error and w._frame == shown
    finally:
        w.close()
