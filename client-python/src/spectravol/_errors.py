"""The one exception type of the client."""

from __future__ import annotations

from typing import Any, Mapping, Optional

__all__ = ["SpectravolError"]


class SpectravolError(Exception):
    """An error answered by the server, or a failure to reach it.

    Server errors carry the HTTP ``status`` and the fields of the server's error body,
    ``{"error": {"code", "message", "field"}}``: ``code`` is machine-readable (``dataset_not_found``,
    ``out_of_range``, ``queue_full``, ...), ``message`` is for people, and ``field`` names the offending
    parameter or JSON path (``width``, ``camera.elevation_deg``, ``body``) where the server says which.

    Transport failures have ``status`` ``None`` and ``code`` ``"connection_error"``, ``"timeout"`` or
    ``"protocol_error"``; the underlying httpx exception is the ``__cause__``.

    ``retry_after`` is the server's ``Retry-After`` in seconds (503 answers), ``attempts`` how many requests were
    made (more than 1 when a 503 was retried).
    """

    status: Optional[int]
    code: str
    message: str
    field: Optional[str]
    retry_after: Optional[float]
    attempts: int
    headers: Mapping[str, str]

    def __init__(
        self,
        status: Optional[int],
        code: str,
        message: str,
        field: Optional[str] = None,
        *,
        retry_after: Optional[float] = None,
        attempts: int = 1,
        headers: Optional[Mapping[str, str]] = None,
    ) -> None:
        super().__init__(status, code, message, field)
        self.status = status
        self.code = code
        self.message = message
        self.field = field
        self.retry_after = retry_after
        self.attempts = attempts
        self.headers = dict(headers or {})

    def __str__(self) -> str:
        where = f" (field {self.field})" if self.field else ""
        status = f"{self.status} " if self.status is not None else ""
        return f"{status}{self.code}: {self.message}{where}"

    def __repr__(self) -> str:
        return (
            f"SpectravolError(status={self.status!r}, code={self.code!r}, message={self.message!r}, "
            f"field={self.field!r})"
        )

    def __reduce__(self) -> Any:
        # Keyword-only arguments survive pickling (multiprocessing, concurrent.futures).
        return (
            _rebuild,
            (self.status, self.code, self.message, self.field, self.retry_after, self.attempts, dict(self.headers)),
        )


def _rebuild(
    status: Optional[int],
    code: str,
    message: str,
    field: Optional[str],
    retry_after: Optional[float],
    attempts: int,
    headers: Mapping[str, str],
) -> SpectravolError:
    return SpectravolError(
        status, code, message, field, retry_after=retry_after, attempts=attempts, headers=headers
    )
