// The transfer-function editor's model, no DOM: points with a value (data units), a colour (linear sRGB), an opacity
// and a material, kept sorted by value; what a render request sends for them; the editor canvas's coordinates.
// Unit-tested under Node's built-in test runner (client-web/test/tf-model.test.js).
//
// A point's material is one of:
// - FROM_COLOUR (null): the material derived from the transfer function at the point's value (the server's derived
//   materials, sent as a material point without a material);
// - BLEND: none of its own; the material map blends its neighbours' materials there (the point is left out of the
//   map). What the points of a loaded transfer function get between the points of its material map, so that a preset
//   or a dataset's defaults render in the editor exactly as they do without it;
// - a library name from GET /api/v1/materials.
// Without any library material the spectral modes derive every material from the transfer function.

export const FROM_COLOUR = null;
export const BLEND = ":blend";
/** The server's most points per transfer function or material map. */
export const MAX_POINTS = 256;

/** True when `material` names a library material. */
export function isLibraryMaterial(material) {
  return typeof material === "string" && material !== BLEND && material !== "";
}

export function hasLibraryMaterial(points) {
  return points.some((p) => isLibraryMaterial(p.material));
}

/** The material a new point gets: blending its neighbours where some points have library materials, so that adding
 * a point changes nothing until it is edited; else derived from its colour, like every other point. */
export function newPointMaterial(points) {
  return hasLibraryMaterial(points) ? BLEND : FROM_COLOUR;
}

function clamp(v, lo, hi) {
  return Math.max(lo, Math.min(hi, v));
}

function copyPoint(p) {
  return { value: p.value, rgb: [...p.rgb], alpha: p.alpha, material: p.material };
}

/** The points sorted by value; stable, so that equal values keep their order (a step). */
export function sortPoints(points) {
  return points
    .map((p, i) => [p, i])
    .sort((a, b) => a[0].value - b[0].value || a[1] - b[1])
    .map(([p]) => p);
}

/** Colour and opacity of the transfer function at `value`: linear between points, the end points' beyond them. */
export function evaluate(points, value) {
  if (points.length === 0) return { rgb: [0, 0, 0], alpha: 0 };
  const first = points[0];
  const last = points[points.length - 1];
  if (!(value > first.value)) return { rgb: [...first.rgb], alpha: first.alpha };
  if (value >= last.value) return { rgb: [...last.rgb], alpha: last.alpha };
  const j = points.findIndex((p) => p.value > value);
  const a = points[j - 1];
  const b = points[j];
  const t = (value - a.value) / (b.value - a.value);
  return { rgb: a.rgb.map((c, i) => c + t * (b.rgb[i] - c)), alpha: a.alpha + t * (b.alpha - a.alpha) };
}

/**
 * Adds a point at `value` (clamped to `domain`) with the transfer function's colour there and the opacity `alpha`
 * (the transfer function's when not given). Returns { points, index } with the new point's index, or the points
 * unchanged and index -1 when MAX_POINTS are reached.
 */
export function addPoint(points, value, domain, alpha) {
  if (points.length >= MAX_POINTS) return { points, index: -1 };
  const v = clamp(value, domain[0], domain[1]);
  const here = evaluate(points, v);
  const point = {
    value: v,
    rgb: here.rgb,
    alpha: clamp(alpha ?? here.alpha, 0, 1),
    material: newPointMaterial(points),
  };
  const out = sortPoints([...points.map(copyPoint), point]);
  return { points: out, index: out.indexOf(point) };
}

/**
 * Moves point `index` to `value` (clamped to `domain`) and, when given, `alpha` (clamped to [0, 1]). A point moved
 * past its neighbours is sorted in among them; returns { points, index } with its new index.
 */
export function movePoint(points, index, { value, alpha }, domain) {
  if (!points[index]) return { points, index };
  const moved = copyPoint(points[index]);
  if (Number.isFinite(value)) moved.value = clamp(value, domain[0], domain[1]);
  if (Number.isFinite(alpha)) moved.alpha = clamp(alpha, 0, 1);
  const out = sortPoints(points.map((p, i) => (i === index ? moved : copyPoint(p))));
  return { points: out, index: out.indexOf(moved) };
}

/** Sets point `index`'s colour (`rgb`, linear, each >= 0) and/or material. */
export function updatePoint(points, index, { rgb, material }) {
  return points.map((p, i) => {
    if (i !== index) return copyPoint(p);
    const q = copyPoint(p);
    if (Array.isArray(rgb) && rgb.length === 3) q.rgb = rgb.map((c) => (Number.isFinite(c) ? Math.max(0, c) : 0));
    if (material !== undefined) q.material = material;
    return q;
  });
}

/** Removes point `index`; the last point stays (a transfer function needs one). Returns { points, index } with the
 * index of the point to select next (the removed one's neighbour), or -1 when nothing was removed. */
export function removePoint(points, index) {
  if (points.length <= 1 || !points[index]) return { points, index: -1 };
  const out = points.filter((_, i) => i !== index).map(copyPoint);
  return { points: out, index: Math.min(index, out.length - 1) };
}

/**
 * The editor's points of a transfer function (the API's `{points: [{value, rgb, alpha}]}`) and, where given, a
 * material map (`{points: [{value, material}]}`). Without library materials every point's material is derived from
 * its colour. With them the points are the union of both: a material point keeps its material (at a transfer-function
 * point of the same value, else at a new point with the transfer function's colour there, which leaves the transfer
 * function as it was), and the other points blend (BLEND), so that the map sent back is the one loaded. Inline
 * materials (K and S arrays) cannot be picked in the editor and are left out.
 */
export function fromSpecs(transferFunction, materials) {
  const tf = sortPoints(
    (transferFunction?.points ?? [])
      .filter((p) => Number.isFinite(p?.value))
      .map((p) => ({
        value: p.value,
        rgb: Array.isArray(p.rgb) && p.rgb.length === 3 ? p.rgb.map(Number) : [0, 0, 0],
        alpha: clamp(Number(p.alpha) || 0, 0, 1),
        material: FROM_COLOUR,
      })),
  );
  const named = (materials?.points ?? []).filter((p) => Number.isFinite(p?.value) && isLibraryMaterial(p.material));
  if (named.length === 0) return tf;
  const out = tf.map((p) => ({ ...p, material: BLEND }));
  for (const m of sortPoints(named)) {
    const same = out.find((p) => p.value === m.value && p.material === BLEND);
    if (same) {
      same.material = m.material;
    } else {
      const here = evaluate(tf, m.value);
      out.push({ value: m.value, rgb: here.rgb, alpha: here.alpha, material: m.material });
    }
  }
  return sortPoints(out);
}

/** The request's `transfer_function` for the points. */
export function toTransferFunction(points) {
  return { points: points.map((p) => ({ value: p.value, rgb: [...p.rgb], alpha: p.alpha })) };
}

/**
 * The request's `materials` for the points, or null when no point has a library material (the server then derives
 * every material from the transfer function). BLEND points are left out; FROM_COLOUR points are sent without a
 * material. A material map's values must increase strictly: of points with equal values the first is kept.
 */
export function toMaterials(points) {
  if (!hasLibraryMaterial(points)) return null;
  const out = [];
  for (const p of points) {
    if (p.material === BLEND) continue;
    if (out.length > 0 && !(p.value > out[out.length - 1].value)) continue;
    out.push(isLibraryMaterial(p.material) ? { value: p.value, material: p.material } : { value: p.value });
  }
  return { points: out };
}

/**
 * The value range the editor shows: the values present in the data (`data_range`), widened to hold every point.
 * Never empty.
 */
export function editorDomain(dataRange, points) {
  const values = points.map((p) => p.value).filter(Number.isFinite);
  let lo = Math.min(...(Array.isArray(dataRange) ? dataRange.filter(Number.isFinite) : []), ...values);
  let hi = Math.max(...(Array.isArray(dataRange) ? dataRange.filter(Number.isFinite) : []), ...values);
  if (!Number.isFinite(lo) || !Number.isFinite(hi)) [lo, hi] = [0, 1];
  if (!(hi > lo)) [lo, hi] = [lo - 0.5, lo + 0.5];
  return [lo, hi];
}

// The editor canvas's coordinates, normalised: x in [0, 1] across the domain, y in [0, 1] from the bottom. Opacity
// is drawn on a square-root scale: useful opacities per step are often a few percent, which a linear axis would
// squash against the bottom.

export function valueToX(value, domain) {
  return (value - domain[0]) / (domain[1] - domain[0]);
}

export function xToValue(x, domain) {
  return domain[0] + clamp(x, 0, 1) * (domain[1] - domain[0]);
}

export function alphaToY(alpha) {
  return Math.sqrt(clamp(alpha, 0, 1));
}

export function yToAlpha(y) {
  const c = clamp(y, 0, 1);
  return c * c;
}

/**
 * The histogram's bars in the editor's coordinates: `counts` in equal bins over `range` (the API's `data_histogram`
 * over `data_range`), as [{ x0, x1, height }] with the height on a log scale (the background's bin is often
 * thousands of times the rest), 0 for an empty bin.
 */
export function histogramBars(counts, range, domain) {
  if (!Array.isArray(counts) || counts.length === 0 || !Array.isArray(range)) return [];
  const [lo, hi] = range;
  const width = (hi - lo) / counts.length;
  const top = Math.log1p(Math.max(...counts));
  if (!(top > 0) || !Number.isFinite(width)) return [];
  return counts.map((n, i) => ({
    x0: valueToX(lo + i * width, domain),
    x1: valueToX(lo + (i + 1) * width, domain),
    height: Math.log1p(Math.max(0, n)) / top,
  }));
}

/** The index of the point nearest (x, y) (normalised, `aspect` = width / height of the canvas) within `radius`
 * (a fraction of the height), or -1. */
export function hitPoint(points, x, y, domain, aspect, radius) {
  let best = -1;
  let bestD = radius;
  points.forEach((p, i) => {
    const dx = (valueToX(p.value, domain) - x) * aspect;
    const dy = alphaToY(p.alpha) - y;
    const d = Math.hypot(dx, dy);
    if (d <= bestD) {
      best = i;
      bestD = d;
    }
  });
  return best;
}

// Colours: the API's are linear sRGB; the colour picker's are sRGB-encoded hex. IEC 61966-2-1 curves.

function encode(c) {
  const v = clamp(c, 0, 1);
  return v <= 0.0031308 ? 12.92 * v : 1.055 * Math.pow(v, 1 / 2.4) - 0.055;
}

function decode(c) {
  return c <= 0.04045 ? c / 12.92 : Math.pow((c + 0.055) / 1.055, 2.4);
}

/** `#rrggbb` of a linear colour (components above 1 shown as 1). */
export function linearToHex(rgb) {
  return `#${rgb
    .map((c) => Math.round(encode(Number(c) || 0) * 255).toString(16).padStart(2, "0"))
    .join("")}`;
}

/** The linear colour of `#rrggbb`, or null for anything else. */
export function hexToLinear(hex) {
  const m = /^#([0-9a-f]{2})([0-9a-f]{2})([0-9a-f]{2})$/i.exec(String(hex).trim());
  if (!m) return null;
  return m.slice(1).map((h) => decode(parseInt(h, 16) / 255));
}

/** A short label of a value for the editor (4 significant digits, no exponent for everyday ranges). */
export function formatValue(v) {
  if (!Number.isFinite(v)) return "-";
  const a = Math.abs(v);
  if (a !== 0 && (a < 1e-3 || a >= 1e6)) return v.toExponential(2);
  return String(Number(v.toPrecision(4)));
}
