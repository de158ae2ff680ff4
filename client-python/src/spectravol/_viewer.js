// spectravol's notebook viewer (anywidget front end). It only shows the frames Python sends and reports pointer
// input; the scheduling (previews while dragging, a full frame after, never a stale one) runs in Python
// (spectravol/scheduling.py, the web client's rules).

const SETTLE_MS = 180; // no wheel input for this long ends a zoom

function render({ model, el }) {
  const root = document.createElement("div");
  root.className = "spectravol-viewer";
  const img = document.createElement("img");
  img.draggable = false;
  img.alt = "spectravol frame";
  const status = document.createElement("div");
  status.className = "spectravol-status";
  const error = document.createElement("div");
  error.className = "spectravol-error";
  root.append(img, status, error);
  el.append(root);

  let url = null;
  function size() {
    // Previews are smaller images; the element keeps the full frame's size, so they are scaled up.
    img.style.width = `${model.get("width")}px`;
    img.style.height = `${model.get("height")}px`;
  }
  function show() {
    const data = model.get("_frame");
    if (!data || data.byteLength === 0) return;
    const next = URL.createObjectURL(new Blob([data], { type: `image/${model.get("_frame_format")}` }));
    const previous = url;
    url = next;
    img.src = next;
    if (previous) URL.revokeObjectURL(previous);
  }
  function text() {
    status.textContent = model.get("status");
    error.textContent = model.get("error");
    error.hidden = !model.get("error");
  }
  model.on("change:_frame", show);
  model.on("change:width", size);
  model.on("change:height", size);
  model.on("change:status", text);
  model.on("change:error", text);
  size();
  show();
  text();

  // Drags: motion is summed and sent at most once per animation frame.
  let down = null;
  let moved = false;
  let acc = { dx: 0, dy: 0 };
  let scheduled = false;
  function flush() {
    scheduled = false;
    if (acc.dx !== 0 || acc.dy !== 0) {
      model.send({ type: "drag", dx: acc.dx, dy: acc.dy });
      acc = { dx: 0, dy: 0 };
    }
  }
  img.addEventListener("pointerdown", (ev) => {
    img.setPointerCapture(ev.pointerId);
    down = { id: ev.pointerId, x: ev.clientX, y: ev.clientY };
    moved = false;
    ev.preventDefault();
  });
  img.addEventListener("pointermove", (ev) => {
    if (!down || ev.pointerId !== down.id) return;
    const dx = ev.clientX - down.x;
    const dy = ev.clientY - down.y;
    down.x = ev.clientX;
    down.y = ev.clientY;
    if (dx === 0 && dy === 0) return;
    moved = true;
    acc.dx += dx;
    acc.dy += dy;
    if (!scheduled) {
      scheduled = true;
      requestAnimationFrame(flush);
    }
  });
  function end(ev) {
    if (!down || ev.pointerId !== down.id) return;
    down = null;
    flush();
    // Only a real drag ends in a new full frame; a plain click changed nothing.
    if (moved) model.send({ type: "end" });
  }
  img.addEventListener("pointerup", end);
  img.addEventListener("pointercancel", end);
  img.addEventListener("dblclick", () => model.send({ type: "reset" }));
  let settle = 0;
  img.addEventListener(
    "wheel",
    (ev) => {
      ev.preventDefault();
      const dy = ev.deltaMode === 1 ? ev.deltaY * 16 : ev.deltaY; // lines (Firefox) to pixels
      model.send({ type: "zoom", factor: Math.exp(dy * 0.001) });
      clearTimeout(settle);
      settle = setTimeout(() => model.send({ type: "end" }), SETTLE_MS);
    },
    { passive: false },
  );

  return () => {
    clearTimeout(settle);
    if (url) URL.revokeObjectURL(url);
  };
}

export default { render };
