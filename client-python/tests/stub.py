"""A tiny scripted HTTP server for what the real one does not do on cue: answers in a given order, slow answers."""

from __future__ import annotations

import io
import json
import threading
import time
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Callable, Dict, Iterator, List, Optional, Tuple
from contextlib import contextmanager
from urllib.parse import parse_qs, urlsplit


@dataclass
class Answer:
    status: int = 200
    body: bytes = b"{}"
    headers: Dict[str, str] = field(default_factory=lambda: {"content-type": "application/json"})
    delay: float = 0.0


def error(status: int, code: str, message: str = "no", retry_after: Optional[str] = None) -> Answer:
    headers = {"content-type": "application/json"}
    if retry_after is not None:
        headers["retry-after"] = retry_after
    body = json.dumps({"error": {"code": code, "message": message, "field": None}}).encode()
    return Answer(status, body, headers)


@dataclass
class Seen:
    method: str
    path: str
    query: Dict[str, List[str]]
    headers: Dict[str, str]
    body: bytes
    at: float


class Stub:
    """Answers each request with ``respond(seen)``; records what it saw."""

    def __init__(self, respond: Callable[[Seen], Answer]) -> None:
        self.respond = respond
        self.seen: List[Seen] = []
        self.lock = threading.Lock()
        self.in_flight = 0
        self.max_in_flight = 0
        self.url = ""


@contextmanager
def serve(respond: Callable[[Seen], Answer]) -> Iterator[Stub]:
    stub = Stub(respond)

    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def log_message(self, *args: Any) -> None:
            pass

        def handle_any(self) -> None:
            length = int(self.headers.get("content-length") or 0)
            if self.headers.get("transfer-encoding", "").lower() == "chunked":
                body = io.BytesIO()
                while True:
                    size = int(self.rfile.readline().strip(), 16)
                    if size == 0:
                        self.rfile.readline()
                        break
                    body.write(self.rfile.read(size))
                    self.rfile.readline()
                data = body.getvalue()
            else:
                data = self.rfile.read(length) if length else b""
            parts = urlsplit(self.path)
            seen = Seen(
                self.command,
                parts.path,
                parse_qs(parts.query),
                {k.lower(): v for k, v in self.headers.items()},
                data,
                time.monotonic(),
            )
            with stub.lock:
                stub.seen.append(seen)
                stub.in_flight += 1
                stub.max_in_flight = max(stub.max_in_flight, stub.in_flight)
            try:
                answer = stub.respond(seen)
                if answer.delay:
                    time.sleep(answer.delay)
                self.send_response(answer.status)
                for k, v in answer.headers.items():
                    self.send_header(k, v)
                self.send_header("content-length", str(len(answer.body)))
                self.end_headers()
                self.wfile.write(answer.body)
            except (BrokenPipeError, ConnectionResetError):
                pass  # the client went away (an aborted request)
            finally:
                with stub.lock:
                    stub.in_flight -= 1

        do_GET = do_POST = do_PUT = do_DELETE = handle_any

    httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    httpd.daemon_threads = True
    stub.url = f"http://127.0.0.1:{httpd.server_address[1]}"
    thread = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)
    thread.start()
    try:
        yield stub
    finally:
        httpd.shutdown()
        httpd.server_close()


def scripted(*answers: Answer) -> Callable[[Seen], Answer]:
    """The answers in order; the last one repeats."""
    queue = list(answers)

    def respond(_seen: Seen) -> Answer:
        return queue.pop(0) if len(queue) > 1 else queue[0]

    return respond


def image_answer(width: int, height: int, fmt: str, delay: float = 0.0, **settings: Any) -> Answer:
    """A frame as the server sends it: the encoded image and its headers."""
    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (width, height), (40, 80, 120)).save(buf, format={"png": "PNG", "jpeg": "JPEG"}[fmt])
    s = {"mode": "rgba", "bands": 31, "step": 0.5, "renderer": "cpu", "width": width, "height": height, "format": fmt}
    s.update(settings)
    return Answer(
        200,
        buf.getvalue(),
        {
            "content-type": f"image/{fmt}",
            "x-render-time-ms": "1.50",
            "x-encode-time-ms": "0.20",
            "x-renderer": "cpu",
            "x-settings": json.dumps(s, separators=(",", ":")),
            "x-cache": "miss",
        },
        delay,
    )


def render_size(seen: Seen) -> Tuple[int, int, str]:
    body = json.loads(seen.body)
    return int(body["width"]), int(body["height"]), str(body.get("format", "png"))
