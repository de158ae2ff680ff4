// The render style, isosurfaces and lighting of the page's controls, no DOM: their state, the dataset's default
// isosurfaces, a light's direction from two angles, and the render request's `style`, `isosurfaces` and `lighting`
// for them (server/src/api/types.rs). Unit-tested under Node's built-in test runner (client-web/test/surfaces.test.js).
//
// A request leaves out what is at the server's default (the style `volume`, the dataset's default isosurfaces, each
// lighting field at VTK's default, the headlight, a white light), so the server's defaults and its frame cache work
// as for a request without the controls; everything else it sends as the controls show it.

import { editorDomain, evaluate, formatValue } from "./tf-model.js";

export const STYLES = Object.freeze(["volume", "isosurface", "mixed"]);
/** The server's most isosurfaces per request. */
export const MAX_ISOSURFACES = 4;
/** The server's colour of a surface that gives none (linear sRGB). */
export const SURFACE_RGB = Object.freeze([0.9, 0.9, 0.9]);
/** The server's lighting defaults (VTK's): `lighting` fields equal to these are left out of a request. */
export const LIGHTING_DEFAULTS = Object.freeze({ ambient: 0.1, diffuse: 0.7, specular: 0.2, shininess: 10 });
/** The server's largest `lighting.shininess`. */
export const MAX_SHININESS = 1000;

/**
 * The light's direction choices: the headlight (no direction: the light comes from the eye along every ray) or
 * azimuth and elevation in degrees (see `directionFromAngles`); "custom" is any other pair of angles.
 */
export const LIGHT_PRESETS = Object.freeze({
  headlight: null,
  "upper-left": Object.freeze({ azimuth: -45, elevation: 45 }),
  "upper-right": Object.freeze({ azimuth: 45, elevation: 45 }),
  side: Object.freeze({ azimuth: 90, elevation: 0 }),
});

function clamp(v, lo, hi) {
  return Math.max(lo, Math.min(hi, v));
}

/** Equal as the server's f32 would hold them. */
function sameF32(a, b) {
  return Math.fround(a) === Math.fround(b);
}

function sameRgb(a, b) {
  return a.length === b.length && a.every((c, i) => sameF32(c, b[i]));
}

/**
 * The surface styles render in every mode, `rgba`, `spectral` and `spectral_refractive`; in `spectral_refractive`
 * the surfaces are found along the refracted paths. An unknown mode renders the volume only.
 */
export function surfaceStylesAllowed(mode) {
  return mode === "rgba" || mode === "spectral" || mode === "spectral_refractive";
}

export function isSurfaceStyle(style) {
  return style === "isosurface" || style === "mixed";
}

/** The style a request in `mode` renders for the chosen `style`: the chosen one in every mode (`volume` for an
 * unknown style or mode). */
export function effectiveStyle(style, mode) {
  return STYLES.includes(style) && surfaceStylesAllowed(mode) ? style : "volume";
}

// ---------------------------------------------------------------------------------------------------------------
// Isosurfaces: {value (data units), rgb (linear sRGB, each in [0, 1]), alpha (opacity), material (a library name, or
// null: the spectral modes reflect the colour's spectrum)}.

/** An isosurface of the API's form (`{value, rgb?, alpha?, material?}`) with the server's defaults filled in. */
export function fromSpec(spec) {
  const rgb = Array.isArray(spec?.rgb) && spec.rgb.length === 3 ? spec.rgb.map((c) => clamp(Number(c) || 0, 0, 1)) : [...SURFACE_RGB];
  const alpha = Number.isFinite(spec?.alpha) ? clamp(spec.alpha, 0, 1) : 1;
  const material = typeof spec?.material === "string" && spec.material !== "" ? spec.material : null;
  return { value: Number(spec?.value), rgb, alpha, material };
}

/**
 * The isosurfaces the server shows when a request names none (server/src/service/job.rs, `default_isosurfaces`): a
 * built-in's own (the dataset's `default_isosurfaces`); else one opaque surface where the transfer function the
 * request sends (the editor's `points`, sorted by value) first turns visible, in its colour there; else one at the
 * middle of the data. Without points, the dataset's listed defaults (those of its default transfer function).
 */
export function defaultIsosurfaces(meta, points) {
  const listed = Array.isArray(meta?.default_isosurfaces)
    ? meta.default_isosurfaces.filter((s) => Number.isFinite(s?.value)).map(fromSpec)
    : [];
  if (meta?.builtin && listed.length > 0) return listed;
  if (Array.isArray(points) && points.length > 0) {
    const visible = points.find((p) => p.alpha > 0);
    if (visible) return [{ value: visible.value, rgb: visible.rgb.map((c) => clamp(c, 0, 1)), alpha: 1, material: null }];
  } else if (listed.length > 0) {
    return listed;
  }
  const [lo, hi] = Array.isArray(meta?.data_range) ? meta.data_range : [0, 1];
  return [{ value: (lo + hi) / 2, rgb: [...SURFACE_RGB], alpha: 1, material: null }];
}

/** The range the iso-value slider covers: the values present in the data, widened to hold every surface. */
export function isoDomain(meta, isosurfaces) {
  return editorDomain(meta?.data_range ?? meta?.value_range, isosurfaces);
}

/**
 * A surface to add: in the middle of the widest gap between the others and the ends of `domain`, in the transfer
 * function's colour there (`points`), opaque. Null when there are MAX_ISOSURFACES already.
 */
export function newIsosurface(isosurfaces, domain, points) {
  if (isosurfaces.length >= MAX_ISOSURFACES) return null;
  const [lo, hi] = domain;
  const stops = [lo, ...isosurfaces.map((s) => clamp(s.value, lo, hi)), hi].sort((a, b) => a - b);
  let value = (lo + hi) / 2;
  let widest = -1;
  for (let i = 1; i < stops.length; i++) {
    if (stops[i] - stops[i - 1] > widest) {
      widest = stops[i] - stops[i - 1];
      value = (stops[i] + stops[i - 1]) / 2;
    }
  }
  const rgb = Array.isArray(points) && points.length > 0 ? evaluate(points, value).rgb.map((c) => clamp(c, 0, 1)) : [...SURFACE_RGB];
  return { value, rgb, alpha: 1, material: null };
}

/** `isosurfaces` with `surface` added; returns { isosurfaces, index } (index -1: none added). */
export function addIsosurface(isosurfaces, surface) {
  if (!surface || isosurfaces.length >= MAX_ISOSURFACES) return { isosurfaces, index: -1 };
  return { isosurfaces: [...isosurfaces.map(copy), copy(surface)], index: isosurfaces.length };
}

/** `isosurfaces` without surface `index` (the last one stays: a surface style needs one); returns
 * { isosurfaces, index } with the surface to select next, -1 when nothing was removed. */
export function removeIsosurface(isosurfaces, index) {
  if (isosurfaces.length <= 1 || !isosurfaces[index]) return { isosurfaces, index: -1 };
  const out = isosurfaces.filter((_, i) => i !== index).map(copy);
  return { isosurfaces: out, index: Math.min(index, out.length - 1) };
}

/** Sets surface `index`'s `value`, `rgb`, `alpha` and/or `material` (values clamped to what the API takes). */
export function updateIsosurface(isosurfaces, index, { value, rgb, alpha, material }) {
  return isosurfaces.map((s, i) => {
    const q = copy(s);
    if (i !== index) return q;
    if (Number.isFinite(value)) q.value = value;
    if (Array.isArray(rgb) && rgb.length === 3) q.rgb = rgb.map((c) => (Number.isFinite(c) ? clamp(c, 0, 1) : 0));
    if (Number.isFinite(alpha)) q.alpha = clamp(alpha, 0, 1);
    if (material !== undefined) q.material = typeof material === "string" && material !== "" ? material : null;
    return q;
  });
}

function copy(s) {
  return { value: s.value, rgb: [...s.rgb], alpha: s.alpha, material: s.material ?? null };
}

/** One surface as a request sends it in `mode`: fields at the server's defaults left out, materials only in the
 * spectral modes. */
export function isosurfaceSpec(surface, mode) {
  const out = { value: surface.value };
  if (!sameRgb(surface.rgb, SURFACE_RGB)) out.rgb = [...surface.rgb];
  if (!sameF32(surface.alpha, 1)) out.alpha = surface.alpha;
  if (mode !== "rgba" && surface.material) out.material = surface.material;
  return out;
}

function sameSpec(a, b) {
  return (
    sameF32(a.value, b.value) &&
    sameRgb(a.rgb ?? SURFACE_RGB, b.rgb ?? SURFACE_RGB) &&
    sameF32(a.alpha ?? 1, b.alpha ?? 1) &&
    (a.material ?? null) === (b.material ?? null)
  );
}

/**
 * The request's `isosurfaces` in `mode`, or null when they render as the dataset's `defaults` do (the server's own
 * then applies, and the frame cache knows the frame).
 */
export function isosurfacesRequest(isosurfaces, defaults, mode) {
  const sent = isosurfaces.map((s) => isosurfaceSpec(s, mode));
  if (Array.isArray(defaults) && defaults.length === sent.length) {
    const d = defaults.map((s) => isosurfaceSpec(s, mode));
    if (sent.every((s, i) => sameSpec(s, d[i]))) return null;
  }
  return sent;
}

/** What the surface picker says of surface `index`: "2: 0.6 bone". */
export function isosurfaceLabel(surface, index, mode) {
  const material = mode !== "rgba" && surface.material ? ` ${surface.material}` : "";
  return `${index + 1}: ${formatValue(surface.value)}${material}`;
}

// ---------------------------------------------------------------------------------------------------------------
// Lighting: {ambient, diffuse, specular, shininess, shadows, light: {headlight, azimuth, elevation, space, rgb}}.

/** The controls' lighting at the server's defaults: VTK's coefficients under a white headlight, no shadows. */
export function defaultLighting() {
  return {
    ...LIGHTING_DEFAULTS,
    shadows: false,
    light: { headlight: true, azimuth: 0, elevation: 0, space: "view", rgb: [1, 1, 1] },
  };
}

function round6(v) {
  const r = Math.round(v * 1e6) / 1e6;
  return r === 0 ? 0 : r; // no -0
}

/**
 * The unit direction toward a light at `azimuthDeg` and `elevationDeg`, as the orbit camera places its eye
 * (shared/src/camera.rs): [cos(el) sin(az), sin(el), cos(el) cos(az)]. In view space (x right, y up, z toward the
 * viewer) azimuth 0 and elevation 0 is a light behind the viewer, a positive azimuth moves it to the right and a
 * positive elevation up; in world space it is the light where a camera at that azimuth and elevation would be.
 * Rounded to 1e-6, so that equal angles give equal requests.
 */
export function directionFromAngles(azimuthDeg, elevationDeg) {
  const a = (azimuthDeg * Math.PI) / 180;
  const e = (elevationDeg * Math.PI) / 180;
  return [Math.cos(e) * Math.sin(a), Math.sin(e), Math.cos(e) * Math.cos(a)].map(round6);
}

/** The azimuth and elevation (degrees) of a direction toward the light; null for a zero or non-finite one. */
export function anglesFromDirection(direction) {
  const [x, y, z] = direction.map(Number);
  const len = Math.hypot(x, y, z);
  if (!(len > 0) || !Number.isFinite(len)) return null;
  return {
    azimuth: (Math.atan2(x, z) * 180) / Math.PI,
    elevation: (Math.asin(clamp(y / len, -1, 1)) * 180) / Math.PI,
  };
}

/** The LIGHT_PRESETS name of `light`, or "custom". */
export function lightPreset(light) {
  if (light.headlight) return "headlight";
  for (const [name, p] of Object.entries(LIGHT_PRESETS)) {
    if (p && p.azimuth === light.azimuth && p.elevation === light.elevation) return name;
  }
  return "custom";
}

/** `light` with the direction of preset `name` ("custom": its angles as they are, no longer the headlight). */
export function withLightPreset(light, name) {
  if (name === "headlight") return { ...light, rgb: [...light.rgb], headlight: true };
  const p = LIGHT_PRESETS[name];
  return { ...light, rgb: [...light.rgb], headlight: false, ...(p ? { azimuth: p.azimuth, elevation: p.elevation } : {}) };
}

/**
 * The request's `lighting` for the controls under `style` (the effective one), or null when all is at the
 * server's defaults. Shadows are sent only for the surface styles (the server refuses them for the volume), the
 * direction only for a light that is not the headlight (with `space` when it is `world`), the colour when not white.
 */
export function lightingRequest(lighting, style) {
  const out = {};
  for (const key of ["ambient", "diffuse", "specular", "shininess"]) {
    if (Number.isFinite(lighting[key]) && !sameF32(lighting[key], LIGHTING_DEFAULTS[key])) out[key] = lighting[key];
  }
  if (lighting.shadows && isSurfaceStyle(style)) out.shadows = true;
  const l = lighting.light;
  const light = {};
  if (!l.headlight) {
    light.direction = directionFromAngles(l.azimuth, l.elevation);
    if (l.space === "world") light.space = "world";
  }
  if (!sameRgb(l.rgb, [1, 1, 1])) light.rgb = l.rgb.map((c) => clamp(c, 0, 1));
  if (Object.keys(light).length > 0) out.light = light;
  return Object.keys(out).length > 0 ? out : null;
}

/**
 * The request's `style`, `isosurfaces` and `lighting` (as an object to merge into the body, each left out at its
 * default) for the chosen `style` in `mode` (every mode takes every style, with its isosurfaces and shadows), the
 * controls' `isosurfaces` against the dataset's `defaults`, and `lighting`.
 */
export function surfaceFields({ style, mode, isosurfaces, defaults, lighting }) {
  const s = effectiveStyle(style, mode);
  const out = {};
  if (s !== "volume") {
    out.style = s;
    const isos = isosurfaceRequestOrNull(isosurfaces, defaults, mode);
    if (isos) out.isosurfaces = isos;
  }
  const l = lighting ? lightingRequest(lighting, s) : null;
  if (l) out.lighting = l;
  return out;
}

function isosurfaceRequestOrNull(isosurfaces, defaults, mode) {
  if (!Array.isArray(isosurfaces) || isosurfaces.length === 0) return null; // none shown: the server's defaults
  return isosurfacesRequest(isosurfaces.slice(0, MAX_ISOSURFACES), defaults, mode);
}
