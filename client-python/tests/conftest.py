"""Fixtures: the real spectravol server, started once for the session from the built binary.

The binary is ``$SPECTRAVOL_BIN``, else ``target/debug/spectravol`` of this repository (``scripts/test`` builds it
with the workspace's tests; ``cargo build -p spectravol-server --bin spectravol`` does too). Nothing is built here;
a missing binary fails every test that needs the server, with the command to build it.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, List, Optional, Sequence

import httpx
import numpy as np
import pytest

import spectravol

REPO = Path(__file__).resolve().parents[2]

#: The limits of the session's server, which the error tests run into.
MAX_UPLOAD_BYTES = 2_000_000
MAX_JSON_BYTES = 64 * 1024
MAX_DIM = 512
MAX_WIDTH = 1024

SERVER_ARGS = [
    "--max-upload-bytes", str(MAX_UPLOAD_BYTES),
    "--max-json-bytes", str(MAX_JSON_BYTES),
    "--max-dim", str(MAX_DIM),
    "--max-width", str(MAX_WIDTH),
    # One upload at a time: test_retry holds it with a slow upload to get real 503s.
    "--max-upload-concurrency", "1",
    "--memory-budget-mib", "1024",
    "--shutdown-timeout-s", "2",
]


def binary() -> Path:
    given = os.environ.get("SPECTRAVOL_BIN")
    path = Path(given) if given else REPO / "target" / "debug" / "spectravol"
    if not path.is_file() or not os.access(path, os.X_OK):
        how = f"SPECTRAVOL_BIN={given}" if given else f"{path} (SPECTRAVOL_BIN is not set)"
        pytest.fail(
            f"the spectravol server binary is missing: {how}. Build it with "
            "`cargo build -p spectravol-server --bin spectravol` (scripts/test does), or point SPECTRAVOL_BIN at one.",
            pytrace=False,
        )
    return path


class Server:
    """A running ``spectravol serve``; ``log()`` is its output so far."""

    def __init__(self, process: "subprocess.Popen[str]", url: str, lines: List[str]) -> None:
        self.process = process
        self.url = url
        self._lines = lines

    def log(self) -> str:
        return "".join(self._lines)


@contextmanager
def run_server(extra_args: Sequence[str] = (), startup_timeout: float = 60.0) -> Iterator[Server]:
    """Starts the server on 127.0.0.1 with a free port (``--addr 127.0.0.1:0``; the port is read from its
    ``listening addr=...`` log line), waits for ``/health`` and stops it (SIGTERM, then SIGKILL) afterwards."""
    exe = binary()
    env = {k: v for k, v in os.environ.items() if not k.startswith("SPECTRAVOL_")}
    env.setdefault("RUST_LOG", "info")
    runtime_dir: Optional[tempfile.TemporaryDirectory[str]] = None
    if not env.get("XDG_RUNTIME_DIR") or not Path(env["XDG_RUNTIME_DIR"]).is_dir():
        runtime_dir = tempfile.TemporaryDirectory(prefix="spectravol-xdg-")
        env["XDG_RUNTIME_DIR"] = runtime_dir.name
    env["NO_COLOR"] = "1"
    proc = subprocess.Popen(
        [str(exe), "serve", "--addr", "127.0.0.1:0", *extra_args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        text=True,
        env=env,
    )
    lines: List[str] = []
    found = threading.Event()
    addr: List[str] = []

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            m = re.search(r"listening addr=(\S+)", line)
            if m and not addr:
                addr.append(m.group(1))
                found.set()
        found.set()

    threading.Thread(target=pump, name="spectravol-server-log", daemon=True).start()
    try:
        if not found.wait(startup_timeout) or not addr:
            pytest.fail(
                f"the server did not start (exit code {proc.poll()}); its output:\n{''.join(lines)}", pytrace=False
            )
        url = f"http://{addr[0]}"
        deadline = time.monotonic() + startup_timeout
        while True:
            try:
                if httpx.get(f"{url}/health", timeout=5).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"/health did not answer; server output:\n{''.join(lines)}", pytrace=False)
            time.sleep(0.05)
        yield Server(proc, url, lines)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        if runtime_dir is not None:
            runtime_dir.cleanup()


@pytest.fixture(scope="session")
def server() -> Iterator[Server]:
    with run_server(SERVER_ARGS) as s:
        yield s


@pytest.fixture
def client(server: Server) -> Iterator[spectravol.Client]:
    # No retries unless a test asks: a 503 here would be a failure worth seeing.
    with spectravol.Client(server.url, timeout=60, max_retries=0) as c:
        yield c
