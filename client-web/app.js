// spectravol web client: orbits a camera around a volume and shows frames from POST /api/v1/datasets/{id}/render
// (the dataset in the path, so that a router in front of several replicas sends all of a dataset's frames to one).
// Scheduling: one request in flight; camera moves while it runs are coalesced into one follow-up request, and a
// settings change aborts it. Every answer carries a sequence number and only the newest request's answer is shown.

import { CostModel, planPreview, workUnits } from "./preview.js";
import { keepChoice, tfChoices, tfParams } from "./presets.js";

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);
// Cap on each side of a full frame, in device pixels; `?maxside=` lowers it (tests on slow CPU renderers).
const MAX_SIDE = Math.max(16, Math.min(1024, Number(params.get("maxside")) || 1024));
const SETTLE_MS = 180; // no input for this long ends a wheel/key interaction
const DEFAULT_CAMERA = { azimuth: 30, elevation: 20, distance: 2.5, target: [0, 0, 0] };
const FOV_DEG = 30;

const canvas = $("view");
const ctx = canvas.getContext("2d");

// Everything the tests read (window.spectravol); kept plain data.
const state = {
  camera: structuredClone(DEFAULT_CAMERA),
  datasets: [],
  materialNames: [],
  presets: null, // GET /api/v1/presets?dataset= of the chosen dataset
  seq: 0, // last request issued
  shownSeq: 0, // last frame drawn
  inFlight: false,
  inFlightQuality: null, // "preview" or "full" while a request is in flight
  frames: [], // recent shown frames: {seq, quality, width, height, step, azimuth, elevation, distance}
  last: null, // the last frame shown, same shape plus renderTimeMs, renderer, settings
  error: null, // text of the last error, null after a successful frame
  interacting: false,
  ready: false,
};
window.spectravol = state;

// Measured render cost per dataset, mode and band count: previews are sized from it (preview.js).
const costs = new CostModel();
let controller = null; // AbortController of the request in flight
let pending = null; // quality of a request waiting for the one in flight
let settleTimer = 0;

// ---------------------------------------------------------------------------------------------------------------
// Requests

function fullSize() {
  const r = canvas.getBoundingClientRect();
  const dpr = window.devicePixelRatio || 1;
  let w = Math.max(1, Math.round(r.width * dpr));
  let h = Math.max(1, Math.round(r.height * dpr));
  const scale = Math.min(1, MAX_SIDE / Math.max(w, h)); // keep the aspect ratio under the cap
  return [Math.max(1, Math.round(w * scale)), Math.max(1, Math.round(h * scale))];
}

function settings() {
  return {
    dataset: $("dataset").value,
    mode: $("mode").value,
    step: Number($("step").value),
    bands: $("bands").value.trim(),
    dispersion: $("dispersion").value.trim(),
    tf: $("tf").value,
    materials: $("materials").value,
  };
}

function datasetMeta(id) {
  return state.datasets.find((d) => d.id === id);
}

function materialsPreset(name, meta) {
  if (!name) return null;
  const [lo, hi] = meta ? meta.value_range : [0, 1];
  // Air below a threshold, the chosen material above it.
  return {
    points: [
      { value: lo, material: "air" },
      { value: lo + 0.3 * (hi - lo), material: name },
    ],
  };
}

function costKey(s, bands) {
  return `${s.dataset}|${s.mode}|${bands ?? ""}`;
}

function buildRequest(quality) {
  const s = settings();
  let [w, h] = fullSize();
  let step = s.step;
  let bands = s.bands === "" ? null : Number(s.bands);
  if (quality === "preview") {
    // As large as the measured cost allows at 10 previews per second: at most a quarter of the pixels, twice
    // (or four times) the step, and fewer bands in the spectral modes.
    const spectral = s.mode !== "rgba";
    const plan = planPreview({ width: w, height: h, step, bands, spectral }, undefined);
    const estimate = costs.estimate(costKey(s, plan.bands), costKey(s, bands));
    ({ width: w, height: h, step, bands } = planPreview(
      { width: w, height: h, step, bands, spectral },
      estimate,
      costs.overheadMs,
    ));
  }
  const c = state.camera;
  // Rounded as before, so that the same view gives the same body (the server's frame cache answers repeats).
  const round = (v, digits) => Number(v.toFixed(digits));
  const body = {
    width: w,
    height: h,
    camera: {
      azimuth_deg: round(c.azimuth, 2),
      elevation_deg: round(c.elevation, 2),
      distance: round(c.distance, 3),
      target: c.target.map((v) => round(v, 2)),
    },
    mode: s.mode,
    step,
  };
  if (bands !== null) body.bands = bands;
  if (quality === "preview") {
    // Previews as JPEG at quality 50, as trame does while the user interacts; the final frame stays lossless PNG.
    body.format = "jpeg";
    body.quality = 50;
  }
  const meta = datasetMeta(s.dataset);
  // The transfer function (a preset, a ramp or the dataset's default) applies in every mode: the spectral modes
  // derive their materials from it unless a material preset is chosen.
  for (const [k, v] of Object.entries(tfParams(s.tf, meta?.value_range))) {
    body[k] = k === "transfer_function" ? JSON.parse(v) : v;
  }
  if (s.mode !== "rgba") {
    const m = materialsPreset(s.materials, meta);
    if (m) body.materials = m;
    if (s.mode === "spectral_refractive" && s.dispersion !== "") body.dispersion_tolerance = Number(s.dispersion);
  }
  return {
    url: `/api/v1/datasets/${encodeURIComponent(s.dataset)}/render`,
    body: JSON.stringify(body),
    width: w,
    height: h,
    step,
    key: costKey(s, bands),
  };
}

/// Asks for a frame. `abort`: a settings change makes the frame in flight useless, so cancel it.
function request(quality, { abort = false } = {}) {
  if (!state.ready) return;
  if (state.inFlight && !abort && quality === "preview" && state.inFlightQuality === "full") {
    // The camera moved on: nobody wants the full frame in flight any more. Aborting it closes its connection, and
    // the server stops the frame instead of finishing it, so the preview does not wait behind it.
    abort = true;
  }
  if (state.inFlight && !abort) {
    // Coalesce: a full request is never downgraded by a later preview.
    pending = pending === "full" || quality === "full" ? "full" : "preview";
    return;
  }
  if (controller) controller.abort();
  pending = null;
  send(quality);
}

async function send(quality) {
  const seq = ++state.seq;
  const { url, body, width, height, step, key } = buildRequest(quality);
  const sentAt = performance.now();
  const cam = { ...state.camera };
  controller = new AbortController();
  const signal = controller.signal;
  state.inFlight = true;
  state.inFlightQuality = quality;
  badge(`${quality === "full" ? "rendering" : "preview"}…`);
  try {
    // A POST is not answered from the browser's HTTP cache; the server's frame cache answers repeated views.
    const resp = await fetch(url, { method: "POST", headers: { "content-type": "application/json" }, body, signal });
    if (!resp.ok) {
      throw new Error(await errorText(resp));
    }
    const blob = await resp.blob();
    const bitmap = await createImageBitmap(blob);
    if (seq !== state.seq) {
      bitmap.close(); // superseded while decoding
      return;
    }
    draw(bitmap, quality);
    const renderTimeMs = Number(resp.headers.get("x-render-time-ms"));
    if (resp.headers.get("x-cache") !== "hit") {
      costs.record(key, workUnits(width, height, step), renderTimeMs, performance.now() - sentAt);
    }
    const frame = {
      seq,
      quality,
      width,
      height,
      step,
      azimuth: cam.azimuth,
      elevation: cam.elevation,
      distance: cam.distance,
      renderTimeMs,
      renderer: resp.headers.get("x-renderer") || "",
      settings: parseJson(resp.headers.get("x-settings")),
      shownAt: performance.now(), // ms, for the preview rate the browser test measures
    };
    state.shownSeq = seq;
    state.last = frame;
    state.frames.push(frame);
    if (state.frames.length > 100) state.frames.shift();
    setError(null);
    showInfo(frame);
  } catch (e) {
    if (signal.aborted || seq !== state.seq) return; // superseded: not an error
    setError(String(e.message || e));
  } finally {
    if (seq === state.seq) {
      state.inFlight = false;
      state.inFlightQuality = null;
      controller = null;
      const next = pending;
      pending = null;
      if (next) send(next);
      else if (!state.interacting && state.last && state.last.quality !== "full" && !state.error) send("full");
      // On an error the previous frame stays up; the badge says it is not the requested one.
      else badge(state.error ? "error: showing the last good frame" : state.last ? state.last.quality : "");
    }
  }
}

async function errorText(resp) {
  const body = await resp.text();
  try {
    const e = JSON.parse(body).error;
    const where = e.field ? ` (field ${e.field})` : "";
    return `${resp.status} ${e.code}: ${e.message}${where}`;
  } catch {
    return `${resp.status} ${resp.statusText}: ${body.slice(0, 200)}`;
  }
}

function parseJson(s) {
  try {
    return s ? JSON.parse(s) : null;
  } catch {
    return null;
  }
}

// ---------------------------------------------------------------------------------------------------------------
// Display

function draw(bitmap, quality) {
  // The canvas backing store is always full size; previews are scaled up.
  const [w, h] = fullSize();
  if (canvas.width !== w || canvas.height !== h) {
    canvas.width = w;
    canvas.height = h;
  }
  ctx.imageSmoothingEnabled = true;
  ctx.drawImage(bitmap, 0, 0, w, h);
  bitmap.close();
  canvas.dataset.quality = quality;
}

function badge(text) {
  $("badge").textContent = text;
}

function setError(text) {
  state.error = text;
  const el = $("error");
  el.hidden = !text;
  el.textContent = text || "";
}

function showInfo(f) {
  $("info-frame").textContent = `#${f.seq} ${f.quality} ${f.width}×${f.height} step ${f.step}`;
  $("info-time").textContent = `${f.renderTimeMs.toFixed(1)} ms`;
  $("info-renderer").textContent = f.renderer;
  $("info-settings").textContent = f.settings ? JSON.stringify(f.settings) : "-";
  showCamera();
}

function showCamera() {
  const c = state.camera;
  $("info-camera").textContent =
    `az ${c.azimuth.toFixed(1)}° el ${c.elevation.toFixed(1)}° d ${c.distance.toFixed(2)}`;
}

// ---------------------------------------------------------------------------------------------------------------
// Camera

function orbit(dAz, dEl) {
  const c = state.camera;
  c.azimuth = (((c.azimuth + dAz) % 360) + 360) % 360;
  c.elevation = Math.max(-89, Math.min(89, c.elevation + dEl)); // the poles are invalid for the server
}

function zoom(factor) {
  const c = state.camera;
  c.distance = Math.max(0.2, Math.min(50, c.distance * factor));
}

/// Moves the target by (dx, dy) CSS pixels in the image plane; mm per pixel from the view's height.
function pan(dx, dy) {
  const c = state.camera;
  const meta = datasetMeta($("dataset").value);
  const size = meta ? Math.max(...meta.dims.map((d, i) => d * meta.spacing[i])) : 1;
  const hPx = Math.max(1, canvas.getBoundingClientRect().height);
  const mmPerPx = (2 * c.distance * size * Math.tan((FOV_DEG * Math.PI) / 360)) / hPx;
  // The server's orbit basis (shared/src/camera.rs): forward = -offset, right = forward × up.
  const a = (c.azimuth * Math.PI) / 180, e = (c.elevation * Math.PI) / 180;
  const f = [-Math.cos(e) * Math.sin(a), -Math.sin(e), -Math.cos(e) * Math.cos(a)];
  const u = [-Math.sin(e) * Math.sin(a), Math.cos(e), -Math.sin(e) * Math.cos(a)];
  const r = [f[1] * u[2] - f[2] * u[1], f[2] * u[0] - f[0] * u[2], f[0] * u[1] - f[1] * u[0]];
  for (let i = 0; i < 3; i++) c.target[i] += (-dx * r[i] + dy * u[i]) * mmPerPx;
}

function reset() {
  state.camera = structuredClone(DEFAULT_CAMERA);
  moved();
  endInteraction();
}

/// The camera changed during an interaction: ask for a preview.
function moved() {
  state.interacting = true;
  showCamera();
  request("preview");
}

function endInteraction() {
  clearTimeout(settleTimer);
  state.interacting = false;
  request("full");
}

/// Wheel and key input has no "up" event that ends it: end after a quiet spell.
function settleSoon() {
  clearTimeout(settleTimer);
  settleTimer = setTimeout(() => {
    if (pointers.size === 0) endInteraction();
  }, SETTLE_MS);
}

// Pointer events cover mouse, touch and pen. One pointer orbits (or pans with shift / right button); two pinch.
const pointers = new Map();
let pinch = null;

canvas.addEventListener("pointerdown", (ev) => {
  canvas.setPointerCapture(ev.pointerId);
  canvas.focus();
  pointers.set(ev.pointerId, { x: ev.clientX, y: ev.clientY, pan: ev.button === 2 || ev.shiftKey });
  pinch = pointers.size === 2 ? pinchInfo() : null;
  ev.preventDefault();
});

canvas.addEventListener("pointermove", (ev) => {
  const p = pointers.get(ev.pointerId);
  if (!p) return;
  const dx = ev.clientX - p.x, dy = ev.clientY - p.y;
  p.x = ev.clientX;
  p.y = ev.clientY;
  if (pointers.size >= 2) {
    const now = pinchInfo();
    if (pinch && now.dist > 0) {
      zoom(pinch.dist / now.dist);
      pan(now.cx - pinch.cx, now.cy - pinch.cy);
    }
    pinch = now;
  } else if (p.pan || ev.shiftKey) {
    pan(dx, dy);
  } else {
    orbit(-dx * 0.4, dy * 0.4);
  }
  if (dx !== 0 || dy !== 0) moved();
});

function pointerEnd(ev) {
  if (!pointers.delete(ev.pointerId)) return;
  pinch = pointers.size === 2 ? pinchInfo() : null;
  // Only a real drag ends in a new full frame; a plain click changed nothing.
  if (pointers.size === 0 && state.interacting) endInteraction();
}
canvas.addEventListener("pointerup", pointerEnd);
canvas.addEventListener("pointercancel", pointerEnd);
canvas.addEventListener("contextmenu", (ev) => ev.preventDefault()); // right-drag pans
canvas.addEventListener("dblclick", reset);

function pinchInfo() {
  const [a, b] = [...pointers.values()];
  return { dist: Math.hypot(a.x - b.x, a.y - b.y), cx: (a.x + b.x) / 2, cy: (a.y + b.y) / 2 };
}

canvas.addEventListener(
  "wheel",
  (ev) => {
    ev.preventDefault();
    // deltaMode 1 is lines (Firefox); normalise to pixels.
    const dy = ev.deltaMode === 1 ? ev.deltaY * 16 : ev.deltaY;
    zoom(Math.exp(dy * 0.001));
    moved();
    settleSoon();
  },
  { passive: false },
);

canvas.addEventListener("keydown", (ev) => {
  const step = ev.altKey ? 1 : 5;
  const panPx = 20;
  const keys = {
    ArrowLeft: () => (ev.shiftKey ? pan(-panPx, 0) : orbit(step, 0)),
    ArrowRight: () => (ev.shiftKey ? pan(panPx, 0) : orbit(-step, 0)),
    ArrowUp: () => (ev.shiftKey ? pan(0, -panPx) : orbit(0, step)),
    ArrowDown: () => (ev.shiftKey ? pan(0, panPx) : orbit(0, -step)),
    "+": () => zoom(0.9),
    "=": () => zoom(0.9),
    "-": () => zoom(1 / 0.9),
  };
  if (ev.key === "r" || ev.key === "R" || ev.key === "Home") {
    ev.preventDefault();
    reset();
    return;
  }
  const f = keys[ev.key];
  if (!f) return;
  ev.preventDefault();
  f();
  moved();
  settleSoon();
});

// ---------------------------------------------------------------------------------------------------------------
// Controls

function syncPresetControls() {
  const rgba = $("mode").value === "rgba";
  $("materials").disabled = rgba;
  $("dispersion").disabled = $("mode").value !== "spectral_refractive";
}

function settingsChanged() {
  syncPresetControls();
  state.interacting = false;
  request("full", { abort: true });
}

for (const id of ["mode", "tf", "materials", "step", "bands", "dispersion"]) {
  $(id).addEventListener("change", settingsChanged);
}
$("dataset").addEventListener("change", async () => {
  await loadPresets($("dataset").value);
  settingsChanged();
});

/// Fills the transfer-function select with the choices the dataset offers (its presets from the server).
async function loadPresets(id) {
  let answer = null;
  try {
    answer = await getJson(`/api/v1/presets?dataset=${encodeURIComponent(id)}`);
  } catch {
    // Without the list the default and the ramps remain.
  }
  const choices = tfChoices(answer);
  const keep = keepChoice($("tf").value, choices);
  $("tf").replaceChildren(...choices.map((c) => option(c.value, c.label)));
  $("tf").value = keep;
  state.presets = answer;
}
$("controls").addEventListener("submit", (ev) => ev.preventDefault()); // Enter in a field must not reload
$("reset").addEventListener("click", reset);

let resizeTimer = 0;
new ResizeObserver(() => {
  // Window resizes come in bursts; render once they stop.
  clearTimeout(resizeTimer);
  resizeTimer = setTimeout(() => request("full"), 120);
}).observe(canvas);
// A move between screens changes the device pixel ratio without resizing the element.
matchMedia(`(resolution: ${window.devicePixelRatio || 1}dppx)`).addEventListener?.("change", () => request("full"));

function option(value, text) {
  const o = document.createElement("option");
  o.value = value;
  o.textContent = text;
  return o;
}

async function getJson(url) {
  const resp = await fetch(url, { cache: "no-store" });
  if (!resp.ok) throw new Error(await errorText(resp));
  return resp.json();
}

async function init() {
  $("tf").append(...tfChoices(null).map((c) => option(c.value, c.label)));
  $("materials").append(option("", "dataset default"));
  try {
    const [ds, mats] = await Promise.all([getJson("/api/v1/datasets"), getJson("/api/v1/materials")]);
    state.datasets = ds.datasets;
    for (const d of ds.datasets) $("dataset").append(option(d.id, `${d.id} (${d.dims.join("×")})`));
    const wanted = params.get("dataset");
    if (wanted && ds.datasets.some((d) => d.id === wanted)) $("dataset").value = wanted;
    state.materialNames = mats.materials.map((m) => m.name);
    // Presets need "air" for the empty part of the volume.
    if (state.materialNames.includes("air")) {
      for (const n of state.materialNames.filter((n) => n !== "air")) $("materials").append(option(n, n));
    }
  } catch (e) {
    setError(`cannot load datasets: ${e.message || e}`);
    return;
  }
  await loadPresets($("dataset").value);
  syncPresetControls();
  state.ready = true;
  request("full");
}

init();
