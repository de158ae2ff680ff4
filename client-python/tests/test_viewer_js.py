"""The viewer's front end (spectravol/_viewer.js, as installed) in headless Chromium with a stand-in for
anywidget's model: it shows the frame at the view's size, reports drags (summed per animation frame), the end of a
drag, wheel zoom with its settle, and double-click.

Chromium is what scripts/test installs for the web client's browser test; like that test, this one needs
``SPECTRAVOL_BROWSER_TESTS=1`` to insist on it (scripts/test sets it), and without the variable and without a
browser it is skipped with a note."""

from __future__ import annotations

import base64
import html
import io
import json
import os
import re
import shutil
import subprocess
from importlib import resources
from pathlib import Path

import pytest
from PIL import Image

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


def browser() -> str:
    found = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if found:
        return found
    if os.environ.get("SPECTRAVOL_BROWSER_TESTS") == "1":
        pytest.fail("SPECTRAVOL_BROWSER_TESTS=1 but no chromium is installed (scripts/test installs it)")
    pytest.skip("no chromium: the viewer's front end is not checked (SPECTRAVOL_BROWSER_TESTS=1 insists)")


def test_the_viewer_front_end(tmp_path: Path) -> None:
    exe = browser()
    (tmp_path / "_viewer.js").write_text(
        resources.files("spectravol").joinpath("_viewer.js").read_text(encoding="utf-8"), encoding="utf-8"
    )
    buf = io.BytesIO()
    Image.new("RGB", (8, 6), (200, 10, 10)).save(buf, "PNG")
    (tmp_path / "index.html").write_text(PAGE.replace("FRAME", base64.b64encode(buf.getvalue()).decode()))
    out = subprocess.run(
        [
            exe,
            "--headless=new",
            "--no-sandbox",
            "--disable-gpu",
            "--allow-file-access-from-files",
            f"--user-data-dir={tmp_path / 'profile'}",
            "--virtual-time-budget=5000",
            "--dump-dom",
            (tmp_path / "index.html").as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    m = re.search(r'<pre id="out">(.*?)</pre>', out.stdout, flags=re.S)
    assert m and m.group(1) != "pending", f"the page did not finish: {out.stdout[-2000:]} {out.stderr[-2000:]}"
    got = json.loads(html.unescape(m.group(1)))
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
