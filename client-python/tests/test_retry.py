"""503s are retried after Retry-After, within bounds; nothing else is. Against a scripted server, and against the
real one held busy by a slow upload."""

from __future__ import annotations

import json
import socket
import threading
import time
from email.utils import formatdate
from typing import List, Tuple

import numpy as np
import pytest

import spectravol
from spectravol import RetryPolicy, SpectravolError
from spectravol._http import parse_retry_after
from stub import Answer, error, serve, scripted
from support import marker_volume

HEALTH = Answer(200, json.dumps({"status": "ok"}).encode())


def test_503_is_retried_after_retry_after() -> None:
    waits: List[Tuple[str, float]] = []
    with serve(scripted(error(503, "queue_full", retry_after="0.3"), error(503, "overloaded", retry_after="0.2"), HEALTH)) as stub:
        with spectravol.Client(stub.url, on_retry=lambda e, w: waits.append((e.code, w))) as c:
            started = time.monotonic()
            assert c.health()["status"] == "ok"
            elapsed = time.monotonic() - started
    assert len(stub.seen) == 3
    assert waits == [("queue_full", 0.3), ("overloaded", 0.2)]
    assert elapsed >= 0.5
    gaps = [b.at - a.at for a, b in zip(stub.seen, stub.seen[1:])]
    assert gaps[0] >= 0.3 and gaps[1] >= 0.2, gaps


def test_retries_are_bounded_in_number() -> None:
    with serve(scripted(error(503, "queue_full", retry_after="0"))) as stub:
        with spectravol.Client(stub.url, max_retries=2) as c:
            with pytest.raises(SpectravolError) as e:
                c.health()
    assert (e.value.status, e.value.code, e.value.retry_after, e.value.attempts) == (503, "queue_full", 0.0, 3)
    assert len(stub.seen) == 3


def test_retries_are_bounded_in_total_wait() -> None:
    with serve(scripted(error(503, "queue_full", retry_after="0.25"))) as stub:
        with spectravol.Client(stub.url, max_retries=10, max_retry_wait=0.6) as c:
            started = time.monotonic()
            with pytest.raises(SpectravolError) as e:
                c.health()
            elapsed = time.monotonic() - started
    # Waits of 0.25 s fit twice into 0.6 s; the third would not, so it is not started.
    assert len(stub.seen) == 3 and e.value.attempts == 3
    assert 0.5 <= elapsed < 2.0
    # A Retry-After beyond the bound fails at once.
    with serve(scripted(error(503, "queue_full", retry_after="120"))) as stub:
        with spectravol.Client(stub.url, max_retry_wait=30) as c:
            started = time.monotonic()
            with pytest.raises(SpectravolError):
                c.health()
            assert time.monotonic() - started < 1
    assert len(stub.seen) == 1


def test_no_retry_after_waits_the_default() -> None:
    with serve(scripted(error(503, "overloaded"), HEALTH)) as stub:
        with spectravol.Client(stub.url, retry=RetryPolicy(max_retries=1, default_wait=0.2)) as c:
            c.health()
    assert len(stub.seen) == 2 and stub.seen[1].at - stub.seen[0].at >= 0.2


@pytest.mark.parametrize("status,code", [(500, "internal"), (504, "timeout"), (429, "slow_down"), (502, "bad_gateway")])
def test_other_errors_are_not_retried(status: int, code: str) -> None:
    with serve(scripted(error(status, code, retry_after="0"), HEALTH)) as stub:
        with spectravol.Client(stub.url) as c:
            with pytest.raises(SpectravolError) as e:
                c.health()
    assert (e.value.status, e.value.code, e.value.attempts) == (status, code, 1)
    assert len(stub.seen) == 1


def test_a_retried_upload_sends_its_whole_body_again() -> None:
    created = Answer(201, json.dumps({"id": "ds-1", "dims": [24, 16, 8]}).encode())
    with serve(scripted(error(503, "overloaded", retry_after="0"), created)) as stub:
        with spectravol.Client(stub.url) as c:
            a = marker_volume(3, 7, np.uint16)
            assert c.upload(a, (1, 2, 3), name="again", units="HU")["id"] == "ds-1"
    assert len(stub.seen) == 2
    for seen in stub.seen:
        assert seen.body == a.tobytes()
        assert seen.headers["content-length"] == str(a.nbytes) and "transfer-encoding" not in seen.headers
        assert seen.headers["content-type"] == "application/octet-stream"
        assert seen.query["dims"] == ["24,16,8"] and seen.query["dtype"] == ["u16"]
        assert seen.query["spacing"] == ["1.0,2.0,3.0"] and seen.query["units"] == ["HU"]


def test_a_bearer_token_is_sent() -> None:
    with serve(scripted(HEALTH)) as stub:
        with spectravol.Client(stub.url, token="s3cret") as c:
            c.health()
        with spectravol.Client(stub.url) as c:
            c.health()
    assert stub.seen[0].headers["authorization"] == "Bearer s3cret"
    assert "authorization" not in stub.seen[1].headers


def test_an_error_body_that_is_not_json() -> None:
    page = Answer(502, b"<html><body>Bad gateway</body></html>", {"content-type": "text/html"})
    with serve(scripted(page)) as stub:
        with spectravol.Client(stub.url) as c:
            with pytest.raises(SpectravolError) as e:
                c.health()
    assert (e.value.status, e.value.code, e.value.field) == (502, "http_502", None)
    assert "Bad gateway" in e.value.message


def test_a_timeout() -> None:
    with serve(scripted(Answer(200, b"{}", delay=1.5))) as stub:
        with spectravol.Client(stub.url, timeout=0.3) as c:
            with pytest.raises(SpectravolError) as e:
                c.health()
    assert (e.value.status, e.value.code) == (None, "timeout")


def test_parse_retry_after() -> None:
    assert parse_retry_after("3") == 3.0
    assert parse_retry_after(" 0.25 ") == 0.25
    assert parse_retry_after("-4") == 0.0
    assert parse_retry_after(None) is None
    assert parse_retry_after("soon") is None
    assert parse_retry_after("inf") is None
    now = time.time()
    assert parse_retry_after(formatdate(now + 30, usegmt=True), now=now) == pytest.approx(30, abs=1)
    assert parse_retry_after(formatdate(now - 30, usegmt=True), now=now) == 0.0
    with pytest.raises(ValueError):
        RetryPolicy(max_retries=-1)


class SlowUpload:
    """Holds the real server's only upload permit (--max-upload-concurrency 1): an upload whose body is sent in two
    parts, the second when released."""

    def __init__(self, url: str) -> None:
        host, port = url.removeprefix("http://").split(":")
        self.sock = socket.create_connection((host, int(port)))
        head = (
            "POST /api/v1/datasets?name=slow&dims=100,1,1&dtype=u8 HTTP/1.1\r\n"
            f"Host: {host}\r\nContent-Type: application/octet-stream\r\nContent-Length: 100\r\n\r\n"
        )
        self.sock.sendall(head.encode() + bytes(10))
        time.sleep(0.2)  # the server has the request (and the permit) now

    def release(self) -> str:
        self.sock.sendall(bytes(90))
        data = b""
        while b"\r\n\r\n" not in data:
            data += self.sock.recv(4096)
        head, _, rest = data.partition(b"\r\n\r\n")
        length = int([h for h in head.split(b"\r\n") if h.lower().startswith(b"content-length")][0].split(b":")[1])
        while len(rest) < length:
            rest += self.sock.recv(4096)
        self.sock.close()
        return str(json.loads(rest)["id"])


def test_the_real_server_sheds_uploads_and_the_client_retries(server, client: spectravol.Client) -> None:  # type: ignore[no-untyped-def]
    a = marker_volume(1, 2, np.uint8)
    slow = SlowUpload(server.url)
    ids = []
    try:
        # No retries: the 503 surfaces, with the server's Retry-After.
        with pytest.raises(SpectravolError) as e:
            client.upload(a, 1.0, name="shed")
        assert (e.value.status, e.value.code, e.value.retry_after) == (503, "overloaded", 1.0)
        # With retries: the upload goes through once the slow one is done.
        waits: List[float] = []
        released = threading.Timer(0.5, lambda: ids.append(slow.release()))
        released.start()
        with spectravol.Client(server.url, max_retries=5, on_retry=lambda err, w: waits.append(w)) as patient:
            ds = patient.upload(a, 1.0, name="patient")
        released.join()
        ids.append(ds["id"])
        assert waits and all(w == 1.0 for w in waits)
        assert ds["dims"] == [24, 16, 8]
    finally:
        if not ids:
            slow.release()
        for i in ids:
            client.delete(i)
