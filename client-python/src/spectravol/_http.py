"""HTTP plumbing shared by the blocking client and the notebook's render loop: error bodies, Retry-After and the
bounded retry of 503 answers."""

from __future__ import annotations

import email.utils
import json
import math
import time
from dataclasses import dataclass
from typing import Optional

import httpx

from ._errors import SpectravolError

__all__ = ["RetryPolicy", "error_from_response", "parse_retry_after", "transport_error"]


def parse_retry_after(value: Optional[str], now: Optional[float] = None) -> Optional[float]:
    """Seconds to wait from a ``Retry-After`` header: delta-seconds (fractions accepted) or an HTTP date.

    ``None`` when the header is missing or unreadable; never negative.
    """
    if value is None:
        return None
    value = value.strip()
    if not value:
        return None
    try:
        seconds = float(value)
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(value)
        except (TypeError, ValueError, IndexError):
            return None
        if when is None:
            return None
        seconds = when.timestamp() - (time.time() if now is None else now)
    if not math.isfinite(seconds):
        return None
    return max(0.0, seconds)


def error_from_response(resp: httpx.Response, attempts: int = 1) -> SpectravolError:
    """The :class:`SpectravolError` of a non-2xx answer. The server's JSON body is used when there is one; any
    other body (a proxy's HTML page) gives the code ``http_<status>`` and the start of the body as message."""
    code = f"http_{resp.status_code}"
    message = resp.reason_phrase or "error"
    field: Optional[str] = None
    try:
        body = resp.content
    except httpx.ResponseNotRead:  # a streamed response
        body = resp.read()
    try:
        err = json.loads(body)["error"]
        if isinstance(err, dict):
            code = str(err.get("code") or code)
            message = str(err.get("message") or message)
            f = err.get("field")
            field = None if f is None else str(f)
    except (ValueError, KeyError, TypeError):
        text = body[:300].decode("utf-8", "replace").strip()
        if text:
            message = text
    return SpectravolError(
        resp.status_code,
        code,
        message,
        field,
        retry_after=parse_retry_after(resp.headers.get("retry-after")),
        attempts=attempts,
        headers=dict(resp.headers),
    )


def transport_error(exc: httpx.HTTPError, url: str) -> SpectravolError:
    """A failure to get any answer (refused connection, timeout, broken connection) as a SpectravolError."""
    if isinstance(exc, httpx.TimeoutException):
        code = "timeout"
    elif isinstance(exc, (httpx.ConnectError, httpx.NetworkError)):
        code = "connection_error"
    else:
        code = "protocol_error"
    err = SpectravolError(None, code, f"{url}: {exc or type(exc).__name__}")
    err.__cause__ = exc
    return err


@dataclass(frozen=True)
class RetryPolicy:
    """How 503 answers (``queue_full``, ``overloaded``) are retried: after the server's ``Retry-After`` (``default_wait``
    seconds when it gives none), at most ``max_retries`` times and ``max_wait`` seconds of waiting in all. A wait
    that would go past ``max_wait`` is not started: the 503 is raised at once. ``max_retries=0`` turns retries off.

    Only 503 is retried, whatever its code: ``queue_full`` and ``overloaded`` (shed before any work),
    ``out_of_memory`` and ``device_error`` (a render the GPU could not finish), ``renderer_unavailable``. Renders
    and reads are idempotent and a shed upload stores nothing, so a retry is always safe.
    """

    max_retries: int = 3
    max_wait: float = 30.0
    default_wait: float = 1.0

    def __post_init__(self) -> None:
        if self.max_retries < 0:
            raise ValueError("max_retries must be >= 0")
        if not (self.max_wait >= 0 and math.isfinite(self.max_wait)):
            raise ValueError("max_wait must be a finite number of seconds >= 0")
        if not (self.default_wait >= 0 and math.isfinite(self.default_wait)):
            raise ValueError("default_wait must be a finite number of seconds >= 0")

    def delay(self, err: SpectravolError, retries_done: int, waited: float) -> Optional[float]:
        """Seconds to wait before the next try after ``err``, or ``None`` to give up and raise it."""
        if err.status != 503 or retries_done >= self.max_retries:
            return None
        wait = self.default_wait if err.retry_after is None else err.retry_after
        if waited + wait > self.max_wait:
            return None
        return wait
