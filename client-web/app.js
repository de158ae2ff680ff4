// spectravol web client, the page's view and input: orbits a camera around a volume, edits its transfer function
// and shows frames from POST /api/v1/datasets/{id}/render. The parts without DOM live in their own modules, each
// unit-tested under Node (client-web/test/): camera maths (camera.js), when to ask for which frame (scheduler.js),
// the API (api.js), preview sizes (preview.js), preset choices (presets.js), the editor's model (tf-model.js) and the
// style, isosurface and lighting controls' model (surfaces.js).

import * as cam from "./camera.js";
import * as api from "./api.js";
import { FrameScheduler, PREVIEW } from "./scheduler.js";
import { CostModel, planPreview, workUnits } from "./preview.js";
import { choiceSpecs, keepChoice, tfChoices } from "./presets.js";
import { editorDomain, fromSpecs } from "./tf-model.js";
import { TfEditor } from "./tf-editor.js";
import * as sf from "./surfaces.js";
import { formatValue, hexToLinear, linearToHex } from "./tf-model.js";

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);
// Cap on each side of a full frame, in device pixels; `?maxside=` lowers it (tests on slow CPU renderers).
const MAX_SIDE = Math.max(16, Math.min(1024, Number(params.get("maxside")) || 1024));
const SETTLE_MS = 180; // no input for this long ends a wheel/key interaction

const canvas = $("view");
const ctx = canvas.getContext("2d");

// Measured render cost per dataset, mode and band count: previews are sized from it (preview.js).
const costs = new CostModel();

const scheduler = new FrameScheduler({
  render: renderFrame,
  show: showFrame,
  fail: (e) => setError(String(e)),
  discard: (frame) => frame.bitmap.close(),
  changed: showBadge,
});

const editor = new TfEditor(
  {
    canvas: $("tf-canvas"),
    value: $("tf-value"),
    colour: $("tf-colour"),
    alpha: $("tf-alpha"),
    alphaOut: $("tf-alpha-out"),
    material: $("tf-material"),
    remove: $("tf-delete"),
    lo: $("tf-lo"),
    hi: $("tf-hi"),
    pointBox: $("tf-point"),
  },
  (phase) => {
    state.tfEdited = true;
    followIsoDefaults();
    if (phase === "moving") scheduler.motion();
    else if (phase === "done") scheduler.settle();
    else scheduler.restart();
  },
);

// The style, isosurface and lighting controls (surfaces.js): what the user chose, which the request sends in every
// mode (the style select shows the effective style).
const surf = {
  style: "volume",
  isosurfaces: [], // shown in the controls: the dataset's defaults until edited
  isoEdited: false, // edited since the dataset was loaded; until then they follow the defaults
  selected: 0,
  lighting: sf.defaultLighting(),
};

// Everything the browser test reads (window.spectravol): plain data, and getters JSON.stringify includes.
const state = {
  camera: cam.defaultCamera(),
  datasets: [],
  meta: null, // GET /api/v1/datasets/{id} of the chosen dataset
  materialNames: [],
  presets: null, // GET /api/v1/presets?dataset= of the chosen dataset
  tfSource: "", // the choice last loaded into the editor
  tfEdited: false, // the editor changed since
  frames: [], // recent shown frames: {seq, quality, width, height, step, azimuth, elevation, distance, shownAt}
  last: null, // the last frame shown, same shape plus renderTimeMs, renderer, settings
  lastRequest: null, // {seq, quality, dataset, body} of the last request sent
  error: null, // text of the last error, null after a successful frame
  get seq() {
    return scheduler.seq;
  },
  get shownSeq() {
    return scheduler.shownSeq;
  },
  get inFlight() {
    return scheduler.inFlight;
  },
  get inFlightQuality() {
    return scheduler.inFlightQuality;
  },
  get interacting() {
    return scheduler.interacting;
  },
  get ready() {
    return scheduler.ready;
  },
  get editor() {
    return { points: editor.points, selected: editor.selected, domain: editor.domain };
  },
  get surfaces() {
    return {
      style: surf.style,
      effectiveStyle: sf.effectiveStyle(surf.style, $("mode").value),
      isosurfaces: surf.isosurfaces,
      isoEdited: surf.isoEdited,
      selected: surf.selected,
      defaults: isoDefaults(),
      lighting: surf.lighting,
    };
  },
};
window.spectravol = state;
// The editor itself, for the browser test to find where a point is drawn (TfEditor.pointPosition).
window.spectravolEditor = editor;

// ---------------------------------------------------------------------------------------------------------------
// Requests

function fullSize() {
  const r = canvas.getBoundingClientRect();
  const dpr = window.devicePixelRatio || 1;
  const w = Math.max(1, Math.round(r.width * dpr));
  const h = Math.max(1, Math.round(r.height * dpr));
  const scale = Math.min(1, MAX_SIDE / Math.max(w, h)); // keep the aspect ratio under the cap
  return [Math.max(1, Math.round(w * scale)), Math.max(1, Math.round(h * scale))];
}

function costKey(dataset, mode, bands) {
  return `${dataset}|${mode}|${bands ?? ""}`;
}

/** The frame request of the current view and settings: full size, or a preview sized from the measured cost. */
function frameRequest(quality) {
  const dataset = $("dataset").value;
  const mode = $("mode").value;
  let [width, height] = fullSize();
  let step = Number($("step").value);
  const bandsText = $("bands").value.trim();
  let bands = bandsText === "" ? null : Number(bandsText);
  const key = (b) => costKey(dataset, mode, b);
  if (quality === PREVIEW) {
    // As large as the measured cost allows at 10 previews per second: at most a quarter of the pixels, twice (or
    // four times) the step, and fewer bands in the spectral modes.
    const view = { width, height, step, bands, spectral: mode !== "rgba" };
    const cheap = planPreview(view, undefined);
    ({ width, height, step, bands } = planPreview(view, costs.estimate(key(cheap.bands), key(bands)), costs.overheadMs));
  }
  const dispersionText = $("dispersion").value.trim();
  const body = api.renderBody({
    width,
    height,
    camera: state.camera,
    mode,
    step,
    bands,
    points: editor.points,
    dispersion: dispersionText === "" ? null : Number(dispersionText),
    preview: quality === PREVIEW,
    surfaces: sf.surfaceFields({
      style: surf.style,
      mode,
      isosurfaces: surf.isosurfaces,
      defaults: isoDefaults(),
      lighting: surf.lighting,
    }),
  });
  return { dataset, body, width, height, step, key: key(bands) };
}

/** The scheduler's `render`: sends the request (built now) and decodes its frame. */
async function renderFrame(quality, signal, seq) {
  const req = frameRequest(quality);
  state.lastRequest = { seq, quality, dataset: req.dataset, body: req.body };
  const cameraThen = { ...state.camera };
  const sentAt = performance.now();
  const answer = await api.renderFrame(req.dataset, req.body, signal);
  const bitmap = await createImageBitmap(answer.blob);
  if (!answer.cacheHit) {
    costs.record(req.key, workUnits(req.width, req.height, req.step), answer.renderTimeMs, performance.now() - sentAt);
  }
  return {
    bitmap,
    info: {
      seq,
      quality,
      width: req.width,
      height: req.height,
      step: req.step,
      azimuth: cameraThen.azimuth,
      elevation: cameraThen.elevation,
      distance: cameraThen.distance,
      renderTimeMs: answer.renderTimeMs,
      renderer: answer.renderer,
      settings: answer.settings,
    },
  };
}

function showFrame({ bitmap, info }) {
  draw(bitmap, info.quality);
  const frame = { ...info, shownAt: performance.now() }; // ms, for the preview rate the browser test measures
  state.last = frame;
  state.frames.push(frame);
  if (state.frames.length > 100) state.frames.shift();
  setError(null);
  showInfo(frame);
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

function showBadge() {
  let text;
  if (scheduler.inFlight) text = scheduler.inFlightQuality === PREVIEW ? "preview…" : "rendering…";
  // On an error the previous frame stays up; the badge says it is not the requested one.
  else if (state.error) text = "error: showing the last good frame";
  else text = state.last ? state.last.quality : "";
  $("badge").textContent = text;
}

function setError(text) {
  state.error = text;
  const el = $("error");
  el.hidden = !text;
  el.textContent = text || "";
  showBadge();
}

function showInfo(f) {
  $("info-frame").textContent = `#${f.seq} ${f.quality} ${f.width}×${f.height} step ${f.step}`;
  $("info-time").textContent = Number.isFinite(f.renderTimeMs) ? `${f.renderTimeMs.toFixed(1)} ms` : "-";
  $("info-renderer").textContent = f.renderer;
  $("info-settings").textContent = f.settings ? JSON.stringify(f.settings) : "-";
  showCamera();
}

function showCamera() {
  const c = state.camera;
  $("info-camera").textContent = `az ${c.azimuth.toFixed(1)}° el ${c.elevation.toFixed(1)}° d ${c.distance.toFixed(2)}`;
}

// ---------------------------------------------------------------------------------------------------------------
// Camera input

function setCamera(next) {
  state.camera = next;
  showCamera();
}

function panBy(dx, dy) {
  const viewHeightPx = canvas.getBoundingClientRect().height;
  setCamera(cam.pan(state.camera, dx, dy, { extentMm: cam.extentMm(state.meta), viewHeightPx }));
}

function reset() {
  setCamera(cam.cameraFromSpec(state.meta?.default_camera));
  scheduler.motion();
  endInteraction();
}

function endInteraction() {
  clearTimeout(settleTimer);
  scheduler.settle();
}

/// Wheel and key input has no "up" event that ends it: end after a quiet spell.
let settleTimer = 0;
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
  const dx = ev.clientX - p.x;
  const dy = ev.clientY - p.y;
  p.x = ev.clientX;
  p.y = ev.clientY;
  if (pointers.size >= 2) {
    const now = pinchInfo();
    if (pinch && now.dist > 0) {
      setCamera(cam.zoom(state.camera, pinch.dist / now.dist));
      panBy(now.cx - pinch.cx, now.cy - pinch.cy);
    }
    pinch = now;
  } else if (p.pan || ev.shiftKey) {
    panBy(dx, dy);
  } else {
    setCamera(cam.dragOrbit(state.camera, dx, dy));
  }
  if (dx !== 0 || dy !== 0) scheduler.motion();
});

function pointerEnd(ev) {
  if (!pointers.delete(ev.pointerId)) return;
  pinch = pointers.size === 2 ? pinchInfo() : null;
  // Only a real drag ends in a new full frame; a plain click changed nothing.
  if (pointers.size === 0 && scheduler.interacting) endInteraction();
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
    setCamera(cam.zoom(state.camera, cam.wheelZoomFactor(ev.deltaY, ev.deltaMode)));
    scheduler.motion();
    settleSoon();
  },
  { passive: false },
);

canvas.addEventListener("keydown", (ev) => {
  const deg = ev.altKey ? 1 : 5;
  const panPx = 20;
  const c = state.camera;
  const keys = {
    ArrowLeft: () => (ev.shiftKey ? panBy(-panPx, 0) : setCamera(cam.orbit(c, deg, 0))),
    ArrowRight: () => (ev.shiftKey ? panBy(panPx, 0) : setCamera(cam.orbit(c, -deg, 0))),
    ArrowUp: () => (ev.shiftKey ? panBy(0, -panPx) : setCamera(cam.orbit(c, 0, deg))),
    ArrowDown: () => (ev.shiftKey ? panBy(0, panPx) : setCamera(cam.orbit(c, 0, -deg))),
    "+": () => setCamera(cam.zoom(c, 0.9)),
    "=": () => setCamera(cam.zoom(c, 0.9)),
    "-": () => setCamera(cam.zoom(c, 1 / 0.9)),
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
  scheduler.motion();
  settleSoon();
});

// ---------------------------------------------------------------------------------------------------------------
// Controls

function syncModeControls() {
  editor.setSpectral($("mode").value !== "rgba");
  $("dispersion").disabled = $("mode").value !== "spectral_refractive";
  syncSurfaceControls();
}

// Style, isosurfaces and lighting. Each edit re-renders through the scheduler like the editor's: "moving" (a slider
// or colour being dragged: previews), "done" (it ended: the full frame), "changed" (a discrete change: the full
// frame, what is in flight aborted).

function isoDefaults() {
  return sf.defaultIsosurfaces(state.meta, editor.points);
}

/** Until the isosurfaces are edited they are the dataset's defaults, which for an upload follow the transfer
 * function. */
function followIsoDefaults() {
  if (surf.isoEdited) return;
  surf.isosurfaces = isoDefaults();
  surf.selected = Math.min(surf.selected, surf.isosurfaces.length - 1);
  syncSurfaceControls();
}

function surfaceEdit(phase) {
  syncSurfaceControls();
  if (phase === "moving") scheduler.motion();
  else if (phase === "done") scheduler.settle();
  else scheduler.restart();
}

function editIsosurfaces(isosurfaces, selected, phase) {
  surf.isosurfaces = isosurfaces;
  surf.selected = selected;
  surf.isoEdited = true;
  surfaceEdit(phase);
}

function editSelectedIsosurface(patch, phase) {
  if (!surf.isosurfaces[surf.selected]) return;
  editIsosurfaces(sf.updateIsosurface(surf.isosurfaces, surf.selected, patch), surf.selected, phase);
}

function setIfIdle(el, value) {
  // The control being dragged or typed in keeps what it shows (a range input snaps, a number input reformats).
  if (document.activeElement !== el || el.type === "color") el.value = value;
}

function fillSelect(select, options) {
  if (select.options.length !== options.length || [...select.options].some((o, i) => o.value !== options[i][0] || o.textContent !== options[i][1])) {
    select.replaceChildren(...options.map(([v, label]) => option(v, label)));
  }
}

/** The controls show `surf`, the style allows what it does, and the editor marks the iso values. */
function syncSurfaceControls() {
  const mode = $("mode").value;
  const style = sf.effectiveStyle(surf.style, mode);
  const surfaces = sf.isSurfaceStyle(style);
  $("style").value = style;

  const isos = surf.isosurfaces;
  const iso = isos[surf.selected];
  $("iso-editor").disabled = !surfaces;
  fillSelect(
    $("iso-pick"),
    isos.map((s, i) => [String(i), sf.isosurfaceLabel(s, i, mode)]),
  );
  $("iso-pick").value = String(surf.selected);
  $("iso-add").disabled = !surfaces || isos.length >= sf.MAX_ISOSURFACES;
  $("iso-remove").disabled = !surfaces || isos.length <= 1;
  if (iso) {
    const [lo, hi] = sf.isoDomain(state.meta, isos);
    const slider = $("iso-value");
    slider.min = String(lo);
    slider.max = String(hi);
    setIfIdle(slider, String(iso.value));
    setIfIdle($("iso-number"), String(Number(iso.value.toPrecision(6))));
    $("iso-value-out").textContent = formatValue(iso.value);
    setIfIdle($("iso-colour"), linearToHex(iso.rgb));
    setIfIdle($("iso-alpha"), String(iso.alpha));
    $("iso-alpha-out").textContent = iso.alpha.toFixed(2);
    const options = [["", "none (the colour's)"], ...state.materialNames.map((n) => [n, n])];
    if (iso.material && !options.some(([v]) => v === iso.material)) options.push([iso.material, iso.material]);
    fillSelect($("iso-material"), options);
    $("iso-material").value = iso.material ?? "";
  }
  $("iso-material").disabled = !surfaces || mode === "rgba";
  editor.setMarkers(surfaces ? isos.map((s, i) => ({ value: s.value, rgb: s.rgb, selected: i === surf.selected })) : []);

  const l = surf.lighting;
  for (const key of ["ambient", "diffuse", "specular", "shininess"]) {
    setIfIdle($(key), String(l[key]));
    $(`${key}-out`).textContent = key === "shininess" ? String(l[key]) : l[key].toFixed(2);
  }
  $("shadows").checked = l.shadows && surfaces;
  $("shadows").disabled = !surfaces;
  $("light-dir").value = sf.lightPreset(l.light);
  $("light-space").value = l.light.space;
  setIfIdle($("light-az"), String(l.light.azimuth));
  setIfIdle($("light-el"), String(l.light.elevation));
  $("light-az-out").textContent = `${l.light.azimuth}°`;
  $("light-el-out").textContent = `${l.light.elevation}°`;
  for (const id of ["light-space", "light-az", "light-el"]) $(id).disabled = l.light.headlight;
  setIfIdle($("light-colour"), linearToHex(l.light.rgb));
}

$("style").addEventListener("change", () => {
  surf.style = $("style").value;
  surfaceEdit("changed");
});
$("iso-pick").addEventListener("change", () => {
  surf.selected = Number($("iso-pick").value) || 0;
  syncSurfaceControls();
});
$("iso-add").addEventListener("click", () => {
  const added = sf.addIsosurface(
    surf.isosurfaces,
    sf.newIsosurface(surf.isosurfaces, sf.isoDomain(state.meta, surf.isosurfaces), editor.points),
  );
  if (added.index >= 0) editIsosurfaces(added.isosurfaces, added.index, "changed");
});
$("iso-remove").addEventListener("click", () => {
  const removed = sf.removeIsosurface(surf.isosurfaces, surf.selected);
  if (removed.index >= 0) editIsosurfaces(removed.isosurfaces, removed.index, "changed");
});
for (const [event, phase] of [["input", "moving"], ["change", "done"]]) {
  $("iso-value").addEventListener(event, () => editSelectedIsosurface({ value: Number($("iso-value").value) }, phase));
  $("iso-colour").addEventListener(event, () => {
    const rgb = hexToLinear($("iso-colour").value);
    if (rgb) editSelectedIsosurface({ rgb }, phase);
  });
  $("iso-alpha").addEventListener(event, () => editSelectedIsosurface({ alpha: Number($("iso-alpha").value) }, phase));
  for (const key of ["ambient", "diffuse", "specular", "shininess"]) {
    $(key).addEventListener(event, () => {
      surf.lighting = { ...surf.lighting, [key]: Number($(key).value) };
      surfaceEdit(phase);
    });
  }
  for (const [id, key] of [["light-az", "azimuth"], ["light-el", "elevation"]]) {
    $(id).addEventListener(event, () => {
      surf.lighting = { ...surf.lighting, light: { ...surf.lighting.light, headlight: false, [key]: Number($(id).value) } };
      surfaceEdit(phase);
    });
  }
  $("light-colour").addEventListener(event, () => {
    const rgb = hexToLinear($("light-colour").value);
    if (!rgb) return;
    surf.lighting = { ...surf.lighting, light: { ...surf.lighting.light, rgb } };
    surfaceEdit(phase);
  });
}
$("iso-number").addEventListener("change", () => {
  const v = Number($("iso-number").value);
  if ($("iso-number").value.trim() === "" || !Number.isFinite(v)) return syncSurfaceControls();
  editSelectedIsosurface({ value: v }, "changed");
});
$("iso-material").addEventListener("change", () => editSelectedIsosurface({ material: $("iso-material").value }, "changed"));
$("shadows").addEventListener("change", () => {
  surf.lighting = { ...surf.lighting, shadows: $("shadows").checked };
  surfaceEdit("changed");
});
$("light-dir").addEventListener("change", () => {
  surf.lighting = { ...surf.lighting, light: sf.withLightPreset(surf.lighting.light, $("light-dir").value) };
  surfaceEdit("changed");
});
$("light-space").addEventListener("change", () => {
  surf.lighting = { ...surf.lighting, light: { ...surf.lighting.light, space: $("light-space").value } };
  surfaceEdit("changed");
});
$("lighting-reset").addEventListener("click", () => {
  surf.lighting = sf.defaultLighting();
  surfaceEdit("changed");
});

for (const id of ["mode", "step", "bands", "dispersion"]) {
  $(id).addEventListener("change", () => {
    syncModeControls();
    scheduler.restart();
  });
}

$("dataset").addEventListener("change", async () => {
  await loadDataset($("dataset").value, { keepView: false });
  scheduler.restart();
});

$("tf").addEventListener("change", () => {
  loadChoice($("tf").value);
  scheduler.restart();
});

$("controls").addEventListener("submit", (ev) => ev.preventDefault()); // Enter in a field must not reload
$("reset").addEventListener("click", reset);

let resizeTimer = 0;
new ResizeObserver(() => {
  // Window resizes come in bursts; render once they stop.
  clearTimeout(resizeTimer);
  resizeTimer = setTimeout(() => scheduler.request("full"), 120);
}).observe(canvas);
// A move between screens changes the device pixel ratio without resizing the element.
matchMedia(`(resolution: ${window.devicePixelRatio || 1}dppx)`).addEventListener?.("change", () =>
  scheduler.request("full"),
);

function option(value, text) {
  const o = document.createElement("option");
  o.value = value;
  o.textContent = text;
  return o;
}

/** Loads a transfer-function choice (presets.js) into the editor, over the dataset's histogram. */
function loadChoice(choice) {
  const specs = choiceSpecs(choice, state.meta, state.presets) ?? choiceSpecs("", state.meta, state.presets);
  const points = fromSpecs(specs.transferFunction, specs.materials);
  const meta = state.meta;
  editor.load(points, {
    domain: editorDomain(meta?.data_range ?? meta?.value_range, points),
    counts: meta?.data_histogram,
    range: meta?.data_range,
  });
  state.tfSource = choice;
  state.tfEdited = false;
  followIsoDefaults();
}

/** Fetches the dataset's metadata and presets, fills the transfer-function choices (keeping the current choice where
 * the dataset offers it) and loads the choice into the editor. */
async function loadDataset(id, { keepView }) {
  const [meta, presets] = await Promise.all([
    api.getDataset(id).catch((e) => {
      setError(`cannot load dataset ${id}: ${e}`);
      return state.datasets.find((d) => d.id === id) ?? null;
    }),
    // Without the presets the dataset's default and the ramps remain.
    api.listPresets(id).catch(() => null),
  ]);
  state.meta = meta;
  state.presets = presets;
  const choices = tfChoices(presets);
  const choice = keepChoice(state.tfSource, choices);
  $("tf").replaceChildren(...choices.map((c) => option(c.value, c.label)));
  $("tf").value = choice;
  surf.isoEdited = false; // a new dataset starts at its own isosurfaces
  surf.selected = 0;
  loadChoice(choice);
  if (!keepView) setCamera(cam.cameraFromSpec(meta?.default_camera));
}

async function init() {
  $("tf").append(...tfChoices(null).map((c) => option(c.value, c.label)));
  try {
    const [ds, mats] = await Promise.all([api.listDatasets(), api.listMaterials()]);
    state.datasets = ds.datasets;
    for (const d of ds.datasets) $("dataset").append(option(d.id, `${d.id} (${d.dims.join("×")})`));
    const wanted = params.get("dataset");
    if (wanted && ds.datasets.some((d) => d.id === wanted)) $("dataset").value = wanted;
    state.materialNames = mats.materials.map((m) => m.name);
    editor.setMaterials(state.materialNames);
  } catch (e) {
    setError(`cannot load datasets: ${e}`);
    return;
  }
  await loadDataset($("dataset").value, { keepView: false });
  syncModeControls();
  scheduler.start();
}

init();
