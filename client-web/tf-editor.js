// The transfer-function editor's view and input (DOM): the points drawn on a canvas over the dataset's histogram, the
// selected point's value, colour, opacity and material in form controls. The model is tf-model.js; every edit is
// reported to `onEdit` with its phase, which the page turns into frames through the scheduler:
// "moving" (a drag or slider in progress: previews), "done" (it ended: the full frame), "changed" (a discrete change:
// the full frame, whatever is in flight aborted).

import * as tf from "./tf-model.js";

/** Radius (CSS pixels) within which a press picks a point rather than adding one. */
const HIT_RADIUS_PX = 9;
/** Padding (CSS pixels) around the plot, so that points at the ends can be grabbed. */
const PAD_PX = 7;
/** Keys have no "up" that ends a move: a quiet spell this long does. */
const KEY_SETTLE_MS = 180;

export class TfEditor {
  /**
   * @param {object} el the elements: canvas, value, colour, alpha, alphaOut, material, remove, lo, hi, pointBox
   * @param {(phase: string) => void} onEdit
   */
  constructor(el, onEdit) {
    this.el = el;
    this.onEdit = onEdit;
    this.points = [];
    this.selected = -1;
    this.domain = [0, 1];
    this.bars = [];
    this.materialNames = [];
    this.spectral = false;
    this.drag = null;
    this.keyTimer = 0;
    /** Values marked on the plot (the isosurfaces): [{ value, rgb, selected }]. */
    this.markers = [];
    this.listen();
    new ResizeObserver(() => this.draw()).observe(el.canvas);
  }

  /** Shows `points` over the histogram `counts` (equal bins over `range`), with the value axis over `domain`. */
  load(points, { domain, counts, range }) {
    this.points = points;
    this.domain = domain;
    this.bars = tf.histogramBars(counts, range, domain);
    this.selected = points.length > 0 ? 0 : -1;
    this.el.lo.textContent = tf.formatValue(domain[0]);
    this.el.hi.textContent = tf.formatValue(domain[1]);
    this.sync();
  }

  /** The library's material names, offered for every point. */
  setMaterials(names) {
    this.materialNames = names;
    this.sync();
  }

  /** Marks `markers` ([{ value, rgb, selected }], e.g. the iso values) on the plot as vertical lines. */
  setMarkers(markers) {
    this.markers = markers;
    this.draw();
  }

  /** Materials apply in the spectral modes only; in RGBA their picker is disabled. */
  setSpectral(spectral) {
    this.spectral = spectral;
    this.sync();
  }

  edit(next, index, phase) {
    this.points = next;
    this.selected = index;
    this.sync();
    this.onEdit(phase);
  }

  // -------------------------------------------------------------------------------------------------------------
  // Input

  /** Normalised plot coordinates of a pointer event: x across the domain, y up the opacity axis. */
  plotXY(ev) {
    const r = this.el.canvas.getBoundingClientRect();
    const w = Math.max(1, r.width - 2 * PAD_PX);
    const h = Math.max(1, r.height - 2 * PAD_PX);
    return {
      x: (ev.clientX - r.left - PAD_PX) / w,
      y: 1 - (ev.clientY - r.top - PAD_PX) / h,
      aspect: w / h,
      radius: HIT_RADIUS_PX / h,
    };
  }

  listen() {
    const { canvas, value, colour, alpha, material, remove } = this.el;
    canvas.addEventListener("pointerdown", (ev) => {
      if (ev.button !== 0) return;
      canvas.setPointerCapture(ev.pointerId);
      canvas.focus();
      ev.preventDefault();
      const { x, y, aspect, radius } = this.plotXY(ev);
      const hit = tf.hitPoint(this.points, x, y, this.domain, aspect, radius);
      if (hit >= 0) {
        this.selected = hit;
        this.drag = { id: ev.pointerId, moved: false };
        this.sync();
        return;
      }
      const added = tf.addPoint(this.points, tf.xToValue(x, this.domain), this.domain, tf.yToAlpha(y));
      if (added.index < 0) return;
      this.drag = { id: ev.pointerId, moved: true };
      this.edit(added.points, added.index, "moving");
    });
    canvas.addEventListener("pointermove", (ev) => {
      if (!this.drag || this.drag.id !== ev.pointerId || this.selected < 0) return;
      const { x, y } = this.plotXY(ev);
      const moved = tf.movePoint(
        this.points,
        this.selected,
        { value: tf.xToValue(x, this.domain), alpha: tf.yToAlpha(y) },
        this.domain,
      );
      this.drag.moved = true;
      this.edit(moved.points, moved.index, "moving");
    });
    const end = (ev) => {
      if (!this.drag || this.drag.id !== ev.pointerId) return;
      const { moved } = this.drag;
      this.drag = null;
      if (moved) this.onEdit("done");
    };
    canvas.addEventListener("pointerup", end);
    canvas.addEventListener("pointercancel", end);
    canvas.addEventListener("contextmenu", (ev) => {
      // Right-click on a point deletes it.
      ev.preventDefault();
      const { x, y, aspect, radius } = this.plotXY(ev);
      const hit = tf.hitPoint(this.points, x, y, this.domain, aspect, radius);
      if (hit >= 0) this.removeSelected(hit);
    });
    canvas.addEventListener("keydown", (ev) => this.key(ev));

    value.addEventListener("change", () => {
      const v = Number(value.value);
      if (this.selected < 0 || value.value.trim() === "" || !Number.isFinite(v)) return this.sync();
      const moved = tf.movePoint(this.points, this.selected, { value: v }, this.domain);
      this.edit(moved.points, moved.index, "changed");
    });
    colour.addEventListener("input", () => this.setColour("moving"));
    colour.addEventListener("change", () => this.setColour("done"));
    alpha.addEventListener("input", () => this.setAlpha("moving"));
    alpha.addEventListener("change", () => this.setAlpha("done"));
    material.addEventListener("change", () => {
      if (this.selected < 0) return;
      const m = material.value === "" ? tf.FROM_COLOUR : material.value;
      this.edit(tf.updatePoint(this.points, this.selected, { material: m }), this.selected, "changed");
    });
    remove.addEventListener("click", () => this.removeSelected(this.selected));
  }

  setColour(phase) {
    const rgb = tf.hexToLinear(this.el.colour.value);
    if (this.selected < 0 || !rgb) return;
    this.edit(tf.updatePoint(this.points, this.selected, { rgb }), this.selected, phase);
  }

  setAlpha(phase) {
    if (this.selected < 0) return;
    // The slider is on the canvas's square-root scale.
    const moved = tf.movePoint(this.points, this.selected, { alpha: tf.yToAlpha(Number(this.el.alpha.value)) }, this.domain);
    this.edit(moved.points, moved.index, phase);
  }

  removeSelected(index) {
    const removed = tf.removePoint(this.points, index);
    if (removed.index < 0) return;
    this.edit(removed.points, removed.index, "changed");
  }

  /** Keys on the focused canvas: left/right step the selected point's value (shift: 10x), up/down its opacity,
   * Delete removes it, [ and ] select the previous and next point. */
  key(ev) {
    if (this.selected < 0) return;
    const span = this.domain[1] - this.domain[0];
    const fine = ev.shiftKey ? 10 : 1;
    const p = this.points[this.selected];
    const y = tf.alphaToY(p.alpha);
    const moves = {
      ArrowLeft: { value: p.value - (span / 200) * fine },
      ArrowRight: { value: p.value + (span / 200) * fine },
      ArrowUp: { alpha: tf.yToAlpha(y + 0.02 * fine) },
      ArrowDown: { alpha: tf.yToAlpha(y - 0.02 * fine) },
    };
    if (ev.key === "Delete" || ev.key === "Backspace") {
      ev.preventDefault();
      this.removeSelected(this.selected);
    } else if (ev.key === "[" || ev.key === "]") {
      ev.preventDefault();
      const n = this.points.length;
      this.selected = (this.selected + (ev.key === "]" ? 1 : n - 1)) % n;
      this.sync();
    } else if (moves[ev.key]) {
      ev.preventDefault();
      const moved = tf.movePoint(this.points, this.selected, moves[ev.key], this.domain);
      this.edit(moved.points, moved.index, "moving");
      clearTimeout(this.keyTimer);
      this.keyTimer = setTimeout(() => this.onEdit("done"), KEY_SETTLE_MS);
    }
  }

  /** Where point `index` is drawn, in CSS pixels from the canvas's top-left corner (for the browser test, which
   * drags points with WebDriver), or null. */
  pointPosition(index) {
    const p = this.points[index];
    if (!p) return null;
    const w = this.el.canvas.clientWidth - 2 * PAD_PX;
    const h = this.el.canvas.clientHeight - 2 * PAD_PX;
    return {
      x: PAD_PX + tf.valueToX(p.value, this.domain) * w,
      y: PAD_PX + (1 - tf.alphaToY(p.alpha)) * h,
    };
  }

  // -------------------------------------------------------------------------------------------------------------
  // Display

  /** The controls show the selected point; the canvas is redrawn. */
  sync() {
    const { value, colour, alpha, alphaOut, material, remove, pointBox } = this.el;
    const p = this.points[this.selected];
    pointBox.disabled = !p;
    if (p) {
      value.value = String(Number(p.value.toPrecision(6)));
      colour.value = tf.linearToHex(p.rgb);
      alpha.value = String(tf.alphaToY(p.alpha));
      alphaOut.textContent = p.alpha.toPrecision(3);
      const options = [
        ["", "from colour (derived)"],
        [tf.BLEND, "blend of neighbours"],
        ...this.materialNames.map((n) => [n, n]),
      ];
      // A material the library does not offer (a preset's, on another server) is still shown.
      const current = p.material === tf.FROM_COLOUR ? "" : p.material;
      if (!options.some(([v]) => v === current)) options.push([current, current]);
      if (material.options.length !== options.length || [...material.options].some((o, i) => o.value !== options[i][0])) {
        material.replaceChildren(
          ...options.map(([v, label]) => {
            const o = document.createElement("option");
            o.value = v;
            o.textContent = label;
            return o;
          }),
        );
      }
      material.value = current;
      remove.disabled = this.points.length <= 1;
    }
    material.disabled = !p || !this.spectral;
    this.draw();
  }

  draw() {
    const canvas = this.el.canvas;
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(canvas.clientWidth * dpr));
    const h = Math.max(1, Math.round(canvas.clientHeight * dpr));
    if (canvas.width !== w || canvas.height !== h) {
      canvas.width = w;
      canvas.height = h;
    }
    const ctx = canvas.getContext("2d");
    const pad = PAD_PX * dpr;
    const X = (x) => pad + x * (w - 2 * pad);
    const Y = (y) => h - pad - y * (h - 2 * pad);
    ctx.clearRect(0, 0, w, h);
    ctx.fillStyle = "#15171b";
    ctx.fillRect(0, 0, w, h);

    ctx.fillStyle = "#3b414b";
    for (const b of this.bars) {
      if (b.height <= 0) continue;
      const x0 = X(Math.max(0, b.x0));
      const x1 = Math.max(x0 + 1, X(Math.min(1, b.x1)));
      ctx.fillRect(x0, Y(b.height), x1 - x0, Y(0) - Y(b.height));
    }

    // Marked values (the isosurfaces): dashed vertical lines in their colours, the selected one solid.
    for (const m of this.markers) {
      const x = tf.valueToX(m.value, this.domain);
      if (!(x >= 0 && x <= 1)) continue;
      ctx.save();
      ctx.strokeStyle = tf.linearToHex(m.rgb);
      ctx.lineWidth = (m.selected ? 2 : 1.25) * dpr;
      ctx.setLineDash(m.selected ? [] : [4 * dpr, 3 * dpr]);
      ctx.beginPath();
      ctx.moveTo(X(x), Y(0));
      ctx.lineTo(X(x), Y(1));
      ctx.stroke();
      ctx.restore();
    }

    const pts = this.points;
    if (pts.length === 0) return;
    const xs = pts.map((p) => tf.valueToX(p.value, this.domain));
    const ys = pts.map((p) => tf.alphaToY(p.alpha));
    // The area under the opacity curve in the transfer function's colours; constant beyond the end points.
    const gradient = ctx.createLinearGradient(X(0), 0, X(1), 0);
    pts.forEach((p, i) => gradient.addColorStop(Math.max(0, Math.min(1, xs[i])), tf.linearToHex(p.rgb)));
    ctx.beginPath();
    ctx.moveTo(X(0), Y(0));
    ctx.lineTo(X(0), Y(ys[0]));
    pts.forEach((_, i) => ctx.lineTo(X(xs[i]), Y(ys[i])));
    ctx.lineTo(X(1), Y(ys[ys.length - 1]));
    ctx.lineTo(X(1), Y(0));
    ctx.closePath();
    ctx.globalAlpha = 0.6;
    ctx.fillStyle = gradient;
    ctx.fill();
    ctx.globalAlpha = 1;
    ctx.strokeStyle = "#d8dbe0";
    ctx.lineWidth = 1.5 * dpr;
    ctx.beginPath();
    ctx.moveTo(X(0), Y(ys[0]));
    pts.forEach((_, i) => ctx.lineTo(X(xs[i]), Y(ys[i])));
    ctx.lineTo(X(1), Y(ys[ys.length - 1]));
    ctx.stroke();

    // Points: circles; squares where the point has a library material.
    pts.forEach((p, i) => {
      const selected = i === this.selected;
      const r = (selected ? 6.5 : 5) * dpr;
      const cx = X(xs[i]);
      const cy = Y(ys[i]);
      ctx.beginPath();
      if (tf.isLibraryMaterial(p.material)) ctx.rect(cx - r, cy - r, 2 * r, 2 * r);
      else ctx.arc(cx, cy, r, 0, 2 * Math.PI);
      ctx.fillStyle = tf.linearToHex(p.rgb);
      ctx.fill();
      ctx.lineWidth = (selected ? 2.5 : 1.5) * dpr;
      ctx.strokeStyle = selected ? "#6cb6ff" : "#f0f0f0";
      ctx.stroke();
    });
  }
}
