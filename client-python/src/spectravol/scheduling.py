"""Interactive frame scheduling, as the web client does it (``client-web/app.js`` and ``client-web/preview.js``),
without any I/O or widget: unit-testable, and driven by :class:`spectravol.interactive.RenderLoop`.

- While the camera moves, *previews* are asked for: at most a quarter of the pixels, twice (or four times) the
  step, at most :data:`PREVIEW_BANDS` bands in the spectral modes, JPEG at quality 50; sized from the measured cost
  of recent frames (:class:`CostModel`, :func:`plan_preview`) so that they arrive at about 10 per second.
- When the motion stops, a *full* frame: the view's size and step, lossless PNG.
- At most one request is in flight. Requests asked for while one runs are coalesced into one follow-up (a full
  request is never downgraded to a preview); a preview asked for while a *full* frame is in flight aborts it (the
  camera moved on, nobody wants it), as does a settings change.
- Every request has a sequence number and only the answer to the newest one is shown: a superseded answer is
  dropped, so a stale frame never replaces a newer one.
- After the last preview's answer, with no interaction going on, a full frame follows by itself; after an error
  it does not (the last good frame stays up, and the next interaction asks again).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Dict, Literal, Optional

from .camera import Orbit

__all__ = [
    "MAX_DIVISOR",
    "MAX_STEP",
    "MIN_DIVISOR",
    "PREVIEW_BANDS",
    "PREVIEW_JPEG_QUALITY",
    "PREVIEW_TARGET_MS",
    "STEP_FACTORS",
    "CostModel",
    "FrameRequest",
    "FrameScheduler",
    "Outcome",
    "PreviewPlan",
    "Quality",
    "Send",
    "Ticket",
    "View",
    "frame_request",
    "plan_preview",
    "work_units",
]

Quality = Literal["preview", "full"]

#: Time a preview may take from request to screen: 10 previews per second with 15% to spare for the estimates'
#: error (as client-web/preview.js).
PREVIEW_TARGET_MS = 85.0
#: A preview has at most a quarter of the view's pixels (each side halved)...
MIN_DIVISOR = 2.0
#: ...and at least 1/256 of them (each side cut by 16).
MAX_DIVISOR = 16.0
#: Previews sample at twice the frame's step; at four times when even the smallest preview would be too slow.
STEP_FACTORS = (2.0, 4.0)
#: The server's largest step.
MAX_STEP = 16.0
#: Spectral previews use at most this many bands.
PREVIEW_BANDS = 8
#: Previews are JPEG at this quality; full frames are lossless PNG.
PREVIEW_JPEG_QUALITY = 50
#: The server's default band count.
DEFAULT_BANDS = 31
#: Weight of the newest measurement in the running cost estimates.
SMOOTHING = 0.5


def _round_half_up(x: float) -> int:
    # JavaScript's Math.round (Python's round() rounds halves to even).
    return int(math.floor(x + 0.5))


def work_units(width: int, height: int, step: float) -> float:
    """Work of a frame in the cost model's unit: pixels times samples per unit of ray."""
    return (width * height) / step


class CostModel:
    """Running estimates of render cost (ms per work unit, per key: dataset, mode, bands) and of the fixed overhead
    of a request (network, encoding, decoding, drawing)."""

    def __init__(self) -> None:
        self.ms_per_unit: Dict[str, float] = {}
        self.overhead_ms = 20.0

    def record(self, key: str, units: float, render_ms: Optional[float], round_trip_ms: Optional[float]) -> None:
        """Records a rendered frame: ``render_ms`` as the server reports it, ``round_trip_ms`` from request to
        screen. Cache hits (no render time) and unusable numbers are ignored."""
        if not (units > 0) or render_ms is None or not math.isfinite(render_ms) or render_ms <= 0:
            return
        cost = render_ms / units
        old = self.ms_per_unit.get(key)
        self.ms_per_unit[key] = cost if old is None else old + SMOOTHING * (cost - old)
        if round_trip_ms is not None and math.isfinite(round_trip_ms) and round_trip_ms >= render_ms:
            self.overhead_ms += SMOOTHING * (round_trip_ms - render_ms - self.overhead_ms)

    def estimate(self, key: str, *fallbacks: str) -> Optional[float]:
        """The estimate for ``key``, else for any of ``fallbacks`` (a dearer setting bounds a cheaper one)."""
        for k in (key, *fallbacks):
            v = self.ms_per_unit.get(k)
            if v is not None:
                return v
        return None


@dataclass(frozen=True)
class PreviewPlan:
    width: int
    height: int
    step: float
    bands: Optional[int]
    divisor: float
    predicted_ms: Optional[float]


def plan_preview(
    width: int,
    height: int,
    step: float,
    bands: Optional[int],
    spectral: bool,
    ms_per_unit: Optional[float],
    overhead_ms: float = 0.0,
    target_ms: float = PREVIEW_TARGET_MS,
) -> PreviewPlan:
    """The preview of a ``width`` x ``height`` frame at ``step`` with ``bands`` (``None``: the server's default),
    given the estimated cost (``None`` when nothing is measured yet) and request overhead: the largest preview
    predicted to arrive within ``target_ms``, never more than a quarter of the pixels."""
    preview_bands = min(bands if bands is not None else DEFAULT_BANDS, PREVIEW_BANDS) if spectral else bands
    budget = max(1.0, target_ms - max(0.0, overhead_ms))
    plan: Optional[PreviewPlan] = None
    for factor in STEP_FACTORS:
        s = min(MAX_STEP, step * factor)
        divisor = MIN_DIVISOR
        if ms_per_unit is not None:
            # ms = msPerUnit * (width / d) * (height / d) / s  =>  d = sqrt(msPerUnit * width * height / (s * budget))
            needed = math.sqrt((ms_per_unit * width * height) / (s * budget))
            divisor = min(MAX_DIVISOR, max(MIN_DIVISOR, needed))
        w = max(1, _round_half_up(width / divisor))
        h = max(1, _round_half_up(height / divisor))
        predicted = None if ms_per_unit is None else ms_per_unit * work_units(w, h, s) + overhead_ms
        plan = PreviewPlan(w, h, s, preview_bands, divisor, predicted)
        if predicted is None or predicted <= target_ms:
            break
    assert plan is not None
    return plan


# -------------------------------------------------------------------------------------------------------------
# What to ask for


@dataclass(frozen=True)
class View:
    """What a viewer shows: the dataset, the full frame's size, mode, step, bands and camera, and further render
    request fields in ``options`` (``transfer_function``, ``materials``, ``renderer``, ``dispersion_tolerance``,
    ``background``, ...)."""

    dataset: str
    width: int = 512
    height: int = 512
    mode: str = "rgba"
    step: float = 0.5
    bands: Optional[int] = None
    camera: Orbit = field(default_factory=Orbit)
    options: Dict[str, Any] = field(default_factory=dict)

    def with_camera(self, camera: Orbit) -> "View":
        return replace(self, camera=camera)


@dataclass(frozen=True)
class FrameRequest:
    """A render request's JSON body, with what the cost model needs to learn from its answer."""

    body: Dict[str, Any]
    quality: Quality
    width: int
    height: int
    step: float
    key: str

    @property
    def units(self) -> float:
        return work_units(self.width, self.height, self.step)


def _cost_key(view: View, bands: Optional[int]) -> str:
    return f"{view.dataset}|{view.mode}|{'' if bands is None else bands}"


def frame_request(view: View, quality: Quality, costs: CostModel) -> FrameRequest:
    """The request for a preview or a full frame of ``view`` (the web client's ``buildUrl``)."""
    w, h, step, bands = view.width, view.height, view.step, view.bands
    spectral = view.mode != "rgba"
    if quality == "preview":
        first = plan_preview(w, h, step, bands, spectral, None)
        estimate = costs.estimate(_cost_key(view, first.bands), _cost_key(view, bands))
        plan = plan_preview(w, h, step, bands, spectral, estimate, costs.overhead_ms)
        w, h, step, bands = plan.width, plan.height, plan.step, plan.bands
    body: Dict[str, Any] = {k: v for k, v in view.options.items() if v is not None}
    body.update(
        dataset=view.dataset,
        width=w,
        height=h,
        camera=view.camera.to_json(),
        mode=view.mode,
        step=step,
    )
    if bands is not None:
        body["bands"] = bands
    if quality == "preview":
        body["format"] = "jpeg"
        body["quality"] = PREVIEW_JPEG_QUALITY
    else:
        body.pop("quality", None)
        body["format"] = "png"
    return FrameRequest(body=body, quality=quality, width=w, height=h, step=step, key=_cost_key(view, bands))


# -------------------------------------------------------------------------------------------------------------
# When to ask


@dataclass(frozen=True)
class Ticket:
    """One issued request: its sequence number and quality."""

    seq: int
    quality: Quality


@dataclass(frozen=True)
class Send:
    """Start ``ticket`` now; first abort ``cancel`` (the request in flight), where given."""

    ticket: Ticket
    cancel: Optional[Ticket] = None


@dataclass(frozen=True)
class Outcome:
    """What to do with a finished request: ``show`` its frame (never for a superseded one), whether it was still
    ``current`` (the newest request: only then does its error count), and the request to ``send`` next."""

    show: bool
    current: bool
    send: Optional[Send] = None


class FrameScheduler:
    """The web client's scheduling as a state machine. Each method returns what to send (and what to abort);
    the driver reports every answer with :meth:`finished`. Not thread-safe: drive it from one thread."""

    def __init__(self) -> None:
        self.seq = 0  # last request issued
        self.shown_seq = 0  # last frame shown
        self.in_flight: Optional[Ticket] = None
        self.pending: Optional[Quality] = None  # a request waiting for the one in flight
        self.interacting = False
        self.last_quality: Optional[Quality] = None  # of the last frame shown
        self.error: Optional[str] = None  # of the last request, None after a good frame

    @property
    def idle(self) -> bool:
        return self.in_flight is None and self.pending is None

    # -- events --------------------------------------------------------------------------------------------------

    def moved(self) -> Optional[Send]:
        """The camera changed during an interaction (a drag, a wheel step): ask for a preview."""
        self.interacting = True
        return self.request("preview")

    def end_interaction(self) -> Optional[Send]:
        """The interaction ended (pointer up, or quiet after wheel/keys): ask for a full frame."""
        self.interacting = False
        return self.request("full")

    def settings_changed(self) -> Optional[Send]:
        """Dataset, mode, step, ... changed: the frame in flight is useless; abort it and ask for a full frame."""
        self.interacting = False
        return self.request("full", abort=True)

    def request(self, quality: Quality, abort: bool = False) -> Optional[Send]:
        """Asks for a frame: returns the request to send now, or ``None`` when it was coalesced into a follow-up
        of the request in flight."""
        if self.in_flight is not None and not abort and quality == "preview" and self.in_flight.quality == "full":
            # The camera moved on: nobody wants the full frame in flight any more. Aborting it stops it on the
            # server too, so the preview does not wait behind it.
            abort = True
        if self.in_flight is not None and not abort:
            # Coalesce: a full request is never downgraded by a later preview.
            self.pending = "full" if self.pending == "full" or quality == "full" else "preview"
            return None
        cancel = self.in_flight
        self.pending = None
        return self._send(quality, cancel)

    def finished(self, ticket: Ticket, ok: bool, error: Optional[str] = None) -> Outcome:
        """Reports the answer to ``ticket``: ``ok`` with a frame, else ``error``. An aborted request needs no
        report (reporting it anyway is harmless: it is superseded)."""
        if ticket.seq != self.seq:
            return Outcome(show=False, current=False)  # superseded: dropped, not an error
        if ok:
            self.shown_seq = ticket.seq
            self.last_quality = ticket.quality
            self.error = None
        else:
            self.error = error or "error"
        self.in_flight = None
        nxt = self.pending
        self.pending = None
        if nxt is not None:
            return Outcome(show=ok, current=True, send=self._send(nxt, None))
        if not self.interacting and self.last_quality is not None and self.last_quality != "full" and self.error is None:
            return Outcome(show=ok, current=True, send=self._send("full", None))
        return Outcome(show=ok, current=True)

    def _send(self, quality: Quality, cancel: Optional[Ticket]) -> Send:
        self.seq += 1
        ticket = Ticket(self.seq, quality)
        self.in_flight = ticket
        return Send(ticket, cancel)
