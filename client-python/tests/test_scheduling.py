"""The scheduling rules without any I/O: preview planning (the same cases as client-web/test/preview.test.js) and
the request state machine (client-web/app.js's request/send)."""

from __future__ import annotations

import math
from typing import List, Optional

import pytest

from spectravol import Orbit
from spectravol.scheduling import (
    MAX_DIVISOR,
    MIN_DIVISOR,
    PREVIEW_BANDS,
    PREVIEW_TARGET_MS,
    CostModel,
    FrameScheduler,
    Send,
    Ticket,
    View,
    frame_request,
    plan_preview,
    work_units,
)

VIEW = dict(width=920, height=757, step=0.5, bands=16, spectral=False)


# -- preview planning -------------------------------------------------------------------------------------------


def test_without_a_measurement_a_preview_is_a_quarter_of_the_pixels_at_twice_the_step() -> None:
    p = plan_preview(**VIEW, ms_per_unit=None)
    assert p.divisor == MIN_DIVISOR
    assert (p.width, p.height, p.step) == (460, 379, 1.0)  # 378.5 rounds up, as in JavaScript
    assert p.predicted_ms is None


def test_a_cheap_scene_keeps_the_quarter_pixel_preview() -> None:
    p = plan_preview(**VIEW, ms_per_unit=1 / work_units(920, 757, 0.5))
    assert p.divisor == MIN_DIVISOR


def test_a_dear_scene_gets_the_preview_that_fits_the_budget() -> None:
    ms = 3000 / work_units(920, 757, 0.5)
    p = plan_preview(**VIEW, ms_per_unit=ms, overhead_ms=20)
    assert MIN_DIVISOR < p.divisor < MAX_DIVISOR
    assert p.predicted_ms is not None and p.predicted_ms <= PREVIEW_TARGET_MS * 1.05
    bigger = ms * work_units(p.width + 2, p.height + 2, p.step) + 20
    assert bigger > PREVIEW_TARGET_MS * 0.95


def test_when_even_the_smallest_preview_is_too_slow_the_step_grows_and_the_divisor_stops() -> None:
    p = plan_preview(**VIEW, ms_per_unit=600000 / work_units(920, 757, 0.5), overhead_ms=20)
    assert p.divisor == MAX_DIVISOR
    assert p.step == 2.0
    assert p.width >= 1 and p.height >= 1


def test_spectral_previews_use_at_most_preview_bands() -> None:
    spectral = {**VIEW, "spectral": True}
    assert plan_preview(**{**spectral, "bands": 31}, ms_per_unit=None).bands == PREVIEW_BANDS
    assert plan_preview(**{**spectral, "bands": 4}, ms_per_unit=None).bands == 4
    assert plan_preview(**{**spectral, "bands": None}, ms_per_unit=None).bands == PREVIEW_BANDS
    assert plan_preview(**VIEW, ms_per_unit=None).bands == 16


def test_the_step_never_exceeds_the_servers_maximum() -> None:
    assert plan_preview(**{**VIEW, "step": 12}, ms_per_unit=1e9).step <= 16


def test_the_cost_model() -> None:
    m = CostModel()
    assert m.estimate("a") is None
    m.record("full", 1000, 100, 130)
    assert m.estimate("full") == 0.1
    assert m.estimate("preview", "full") == 0.1
    m.record("full", 1000, 300, 330)
    assert m.estimate("full") == pytest.approx(0.2)
    m.record("full", 1000, 0, 5)  # a cache hit: no render time
    m.record("full", 1000, math.nan, 5)
    m.record("full", 1000, None, 5)
    assert m.estimate("full") == pytest.approx(0.2)
    assert 20 < m.overhead_ms < 30


def test_frame_requests() -> None:
    view = View("head", width=400, height=300, mode="spectral", step=0.5, bands=None, camera=Orbit(10, 20, 3),
                options={"materials": {"points": []}, "quality": 90, "renderer": None})
    costs = CostModel()
    full = frame_request(view, "full", costs)
    assert full.body == {
        "dataset": "head",
        "width": 400,
        "height": 300,
        "camera": {"azimuth_deg": 10.0, "elevation_deg": 20.0, "distance": 3.0},
        "mode": "spectral",
        "step": 0.5,
        "format": "png",
        "materials": {"points": []},
    }
    preview = frame_request(view, "preview", costs)
    assert (preview.width, preview.height, preview.step) == (200, 150, 1.0)
    assert preview.body["format"] == "jpeg" and preview.body["quality"] == 50
    assert preview.body["bands"] == PREVIEW_BANDS
    assert preview.key == "head|spectral|8" and full.key == "head|spectral|"
    # Measured: a dear scene makes the next preview smaller.
    costs.record(preview.key, preview.units, 2000, 2050)
    smaller = frame_request(view, "preview", costs)
    assert smaller.width < preview.width and smaller.height < preview.height


# -- the state machine ------------------------------------------------------------------------------------------


class Driver:
    """Plays the network: keeps what is in flight, answers it when told."""

    def __init__(self) -> None:
        self.s = FrameScheduler()
        self.in_flight: List[Ticket] = []  # the requests not yet answered or aborted
        self.aborted: List[Ticket] = []
        self.shown: List[Ticket] = []
        self.sent: List[Ticket] = []

    def apply(self, send: Optional[Send]) -> None:
        if send is None:
            return
        if send.cancel is not None:
            assert send.cancel in self.in_flight
            self.in_flight.remove(send.cancel)
            self.aborted.append(send.cancel)
        # At most one request in flight, always.
        assert not self.in_flight, f"{send.ticket} sent while {self.in_flight} is in flight"
        self.in_flight.append(send.ticket)
        self.sent.append(send.ticket)

    def answer(self, ok: bool = True, ticket: Optional[Ticket] = None) -> None:
        t = ticket or self.in_flight[0]
        if t in self.in_flight:
            self.in_flight.remove(t)
        out = self.s.finished(t, ok, None if ok else "boom")
        if out.show:
            assert not self.shown or self.shown[-1].seq < t.seq, "a stale frame was shown"
            self.shown.append(t)
        self.apply(out.send)

    def quality(self) -> List[str]:
        return [t.quality for t in self.sent]


def test_a_drag_coalesces_previews_and_ends_with_a_full_frame() -> None:
    d = Driver()
    d.apply(d.s.request("full"))
    d.answer()
    for _ in range(5):
        d.apply(d.s.moved())  # the first goes out, the rest wait as one follow-up
    assert d.quality() == ["full", "preview"] and d.s.pending == "preview"
    d.answer()  # the first preview: the coalesced follow-up goes out
    assert d.quality() == ["full", "preview", "preview"] and d.s.pending is None
    d.apply(d.s.end_interaction())  # while the preview is in flight: a full follow-up
    assert d.s.pending == "full"
    d.answer()
    d.answer()
    assert d.quality() == ["full", "preview", "preview", "full"]
    assert [t.quality for t in d.shown] == ["full", "preview", "preview", "full"]
    assert d.s.idle and d.s.last_quality == "full"


def test_a_full_request_is_never_downgraded() -> None:
    d = Driver()
    d.apply(d.s.moved())
    d.apply(d.s.end_interaction())
    d.apply(d.s.moved())  # a preview after the full one: still full pending
    assert d.s.pending == "full"


def test_a_preview_aborts_a_full_frame_in_flight() -> None:
    d = Driver()
    d.apply(d.s.request("full"))
    full = d.in_flight[0]
    d.apply(d.s.moved())
    assert d.aborted == [full] and d.in_flight[0].quality == "preview"
    # The aborted request's late answer (had it come) is dropped.
    assert d.s.finished(full, True) .show is False


def test_a_settings_change_aborts_whatever_is_in_flight() -> None:
    d = Driver()
    d.apply(d.s.moved())
    preview = d.in_flight[0]
    d.apply(d.s.settings_changed())
    assert d.aborted == [preview] and d.in_flight[0].quality == "full"
    assert not d.s.interacting


def test_after_the_last_preview_a_full_frame_follows_by_itself() -> None:
    d = Driver()
    d.apply(d.s.moved())
    d.s.interacting = False  # e.g. the pointer went up while the preview was in flight, and no full was asked
    d.answer()
    assert d.quality() == ["preview", "full"]
    d.answer()
    assert d.s.idle


def test_no_full_frame_follows_while_interacting_or_after_an_error() -> None:
    d = Driver()
    d.apply(d.s.moved())
    d.answer()  # still interacting: nothing follows
    assert d.s.idle and d.quality() == ["preview"]
    d.s.interacting = False
    d.apply(d.s.moved())
    d.s.interacting = False
    d.answer(ok=False)
    assert d.s.error == "boom" and d.s.idle, "after an error the last good frame stays up"
    d.apply(d.s.end_interaction())
    d.answer()
    assert d.s.error is None and d.shown[-1].quality == "full"


def test_a_superseded_answer_is_never_shown() -> None:
    s = FrameScheduler()
    first = s.request("full")
    assert first is not None
    second = s.settings_changed()
    assert second is not None and second.cancel == first.ticket
    late = s.finished(first.ticket, True)
    assert (late.show, late.current, late.send) == (False, False, None)
    assert s.in_flight == second.ticket, "a late answer does not free the slot of the newest request"
    now = s.finished(second.ticket, True)
    assert now.show and now.current and s.shown_seq == second.ticket.seq


def test_an_error_with_a_pending_request_still_sends_it() -> None:
    d = Driver()
    d.apply(d.s.moved())
    d.apply(d.s.moved())
    d.answer(ok=False)
    assert d.quality() == ["preview", "preview"] and d.s.error == "boom"
    d.answer()
    assert d.s.error is None
