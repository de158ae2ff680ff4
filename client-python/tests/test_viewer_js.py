"""The viewer's front end (spectravol/_viewer.js, as installed) in headless Chromium with a stand-in for
anywidget's model: it shows the frame at the view's size, reports drags (summed per animation frame), the end of a
drag, wheel zoom with its settle, and double-click.

The page is served from 127.0.0.1 and driven over WebDriver (selenium, with the chromedriver that scripts/test
installs for the web client's browser test), waiting in real time for the page to report. Like that test, this one
needs ``SPECTRAVOL_BROWSER_TESTS=1`` to insist on the browser (scripts/test sets it); without the variable and
without a browser it is skipped with a note."""

from __future__ import annotations

import base64
import io
import json
import os
import shutil
import threading
from contextlib import contextmanager
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from typing import Iterator

import pytest
from PIL import Image
from selenium import webdriver
from selenium.common.exceptions import TimeoutException
from selenium.webdriver.chrome.service import Service as ChromeService
from selenium.webdriver.common.by import By
from selenium.webdriver.support.wait import WebDriverWait

PAGE = """<!doctype html><html><body><div id="host"></div><pre id="out">pending</pre>
<script type="module">
import widget from "./_viewer.js";
const bytes = Uint8Array.from(atob("FRAME"), (c) => c.charCodeAt(0));
const state = { _frame: new DataView(bytes.buffer), _frame_format: "png", width: 64, height: 48,
                status: "#1 full", error: "" };
const handlers = {};
const sent = [];
const model = { get: (k) => state[k], on: (ev, f) => (handlers[ev] = f), send: (m) => sent.push(m) };
const el = document.getElementById("host");
widget.render({ model, el });
const img = el.querySelector("img");
img.setPointerCapture = () => {};
const pointer = (type, x, y) =>
  img.dispatchEvent(new PointerEvent(type, { pointerId: 1, clientX: x, clientY: y, bubbles: true }));
const later = (ms) => new Promise((r) => setTimeout(r, ms));
pointer("pointerdown", 10, 10);
pointer("pointermove", 20, 15);
pointer("pointermove", 25, 15);
await new Promise((r) => requestAnimationFrame(() => later(10).then(r)));
pointer("pointerup", 25, 15);
pointer("pointerdown", 5, 5);
pointer("pointerup", 5, 5); // a click: no drag, no "end"
img.dispatchEvent(new WheelEvent("wheel", { deltaY: 100, bubbles: true, cancelable: true }));
await later(300);
img.dispatchEvent(new MouseEvent("dblclick", { bubbles: true }));
state.error = "422 out_of_range: no"; handlers["change:error"]();
await new Promise((r) => (img.complete && img.naturalWidth ? r() : (img.onload = r)));
document.getElementById("out").textContent = JSON.stringify({
  sent, size: [img.style.width, img.style.height], natural: [img.naturalWidth, img.naturalHeight],
  status: el.querySelector(".spectravol-status").textContent,
  error: el.querySelector(".spectravol-error").textContent,
  errorHidden: el.querySelector(".spectravol-error").hidden,
});
</script></body></html>
"""


def browser() -> tuple[str, str]:
    """Chromium and its WebDriver, as scripts/test installs them (Debian's chromium and chromium-driver)."""
    found = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    driver = shutil.which("chromedriver")
    if found and driver:
        return found, driver
    if os.environ.get("SPECTRAVOL_BROWSER_TESTS") == "1":
        pytest.fail("SPECTRAVOL_BROWSER_TESTS=1 but chromium or chromedriver is missing (scripts/test installs them)")
    pytest.skip("no chromium/chromedriver: the viewer's front end is not checked (SPECTRAVOL_BROWSER_TESTS=1 insists)")


@contextmanager
def served(root: Path) -> Iterator[str]:
    """`root` over HTTP on 127.0.0.1 (a module script needs an origin; file:// has none)."""
    handler = partial(QuietHandler, directory=str(root))
    server = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


class QuietHandler(SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: object) -> None:  # noqa: A002 (the stdlib's name)
        pass


def test_the_viewer_front_end(tmp_path: Path) -> None:
    exe, driver_exe = browser()
    (tmp_path / "_viewer.js").write_text(
        resources.files("spectravol").joinpath("_viewer.js").read_text(encoding="utf-8"), encoding="utf-8"
    )
    buf = io.BytesIO()
    Image.new("RGB", (8, 6), (200, 10, 10)).save(buf, "PNG")
    (tmp_path / "index.html").write_text(PAGE.replace("FRAME", base64.b64encode(buf.getvalue()).decode()))
    options = webdriver.ChromeOptions()
    options.binary_location = exe
    for arg in ["--headless=new", "--no-sandbox", "--disable-gpu", f"--user-data-dir={tmp_path / 'profile'}"]:
        options.add_argument(arg)
    # Real time, not a virtual-time budget: the page waits on an animation frame and an image decode, which a
    # budget does not wait for on a busy host (it dumped the page before they came).
    with served(tmp_path) as origin:
        driver = webdriver.Chrome(options=options, service=ChromeService(executable_path=driver_exe))
        try:
            driver.get(f"{origin}/index.html")
            try:
                WebDriverWait(driver, 60).until(lambda d: d.find_element(By.ID, "out").text != "pending")
            except TimeoutException:
                pytest.fail(f"the page did not finish in 60 s: {driver.page_source[-2000:]}")
            got = json.loads(driver.find_element(By.ID, "out").text)
        finally:
            driver.quit()
    assert got["sent"] == [
        {"type": "drag", "dx": 15, "dy": 5},  # two moves in one animation frame: one message
        {"type": "end"},
        {"type": "zoom", "factor": pytest.approx(1.1051709, rel=1e-6)},
        {"type": "end"},  # the wheel's settle
        {"type": "reset"},
    ]
    assert got["size"] == ["64px", "48px"] and got["natural"] == [8, 6], "previews are scaled to the view"
    assert got["status"] == "#1 full"
    assert got["error"] == "422 out_of_range: no" and got["errorHidden"] is False
