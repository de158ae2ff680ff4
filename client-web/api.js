// Access to the spectravol API, no DOM: fetch wrappers that turn the server's JSON errors
// ({"error": {code, message, field}}) into ApiError, and the body of a render request. The body's fields are the
// server's RenderRequest (server/src/api/types.rs).

import { cameraForRequest } from "./camera.js";
import { toMaterials, toTransferFunction } from "./tf-model.js";

/** An answer that is not 2xx: `status`, and the server's `code` and `field` where its body says them. */
export class ApiError extends Error {
  constructor(status, code, message, field = null) {
    super(message);
    this.name = "ApiError";
    this.status = status;
    this.code = code;
    this.field = field;
  }

  /** What the page shows: "422 out_of_range: `bands` must be in 1..=64 (field bands)". */
  toString() {
    const where = this.field ? ` (field ${this.field})` : "";
    return this.code ? `${this.status} ${this.code}: ${this.message}${where}` : `${this.status} ${this.message}`;
  }
}

/** The ApiError of a failed answer's status and body text (the server's JSON error, else the first of the text). */
export function apiError(status, statusText, bodyText) {
  try {
    const e = JSON.parse(bodyText).error;
    if (e && typeof e.message === "string") return new ApiError(status, String(e.code ?? "error"), e.message, e.field ?? null);
  } catch {
    // Not JSON (a proxy's error page): the text itself.
  }
  return new ApiError(status, "", `${statusText}: ${String(bodyText).slice(0, 200)}`.trim());
}

async function check(resp) {
  if (!resp.ok) throw apiError(resp.status, resp.statusText, await resp.text());
  return resp;
}

/** GET `url` as JSON; rejects with an ApiError. `fetchImpl` is for tests. */
export async function getJson(url, fetchImpl = globalThis.fetch) {
  const resp = await check(await fetchImpl(url, { cache: "no-store" }));
  return resp.json();
}

const enc = encodeURIComponent;

export const listDatasets = (f) => getJson("/api/v1/datasets", f);
/** A dataset's metadata with its histogram and defaults (`data_histogram`, `data_range`, `default_*`). */
export const getDataset = (id, f) => getJson(`/api/v1/datasets/${enc(id)}`, f);
export const listMaterials = (f) => getJson("/api/v1/materials", f);
/** The presets resolved for a dataset: each with `suits`, `default`, `transfer_function` and `materials`. */
export const listPresets = (id, f) => getJson(`/api/v1/presets?dataset=${enc(id)}`, f);

/** A header's JSON, or null. */
export function parseJson(text) {
  try {
    return text ? JSON.parse(text) : null;
  } catch {
    return null;
  }
}

/**
 * Renders a frame with `POST /api/v1/datasets/{id}/render` (the dataset in the path, so that a router in front of
 * several replicas sends all of a dataset's frames to one). Resolves to { blob, renderTimeMs, renderer, settings,
 * cacheHit }; rejects with an ApiError, or with the fetch's AbortError when `signal` aborts.
 */
export async function renderFrame(datasetId, body, signal, fetchImpl = globalThis.fetch) {
  // A POST is not answered from the browser's HTTP cache; the server's frame cache answers repeated views.
  const resp = await check(
    await fetchImpl(`/api/v1/datasets/${enc(datasetId)}/render`, {
      method: "POST",
      headers: { "content-type": "application/json" },
      body: JSON.stringify(body),
      signal,
    }),
  );
  const blob = await resp.blob();
  return {
    blob,
    renderTimeMs: Number(resp.headers.get("x-render-time-ms")),
    renderer: resp.headers.get("x-renderer") || "",
    settings: parseJson(resp.headers.get("x-settings")),
    cacheHit: resp.headers.get("x-cache") === "hit",
  };
}

/** JPEG quality of previews (as trame uses while the user interacts); full frames stay lossless PNG. */
export const PREVIEW_JPEG_QUALITY = 50;

/**
 * Where previews light their volume segments: at the sample points (one fetch per segment on the CPU renderer, the
 * light half a step off; docs/peer.md). Full frames keep the server's default, the midpoints. The refractive mode
 * refuses it, so its previews keep the default.
 */
export const PREVIEW_SHADE_AT = "sample_points";

/**
 * The body of a render request: `width` x `height` pixels of `camera` in `mode` at `step` (and `bands` unless null);
 * the editor's `points` as the transfer function in every mode and, in the spectral modes, the material map they
 * make where some point has a library material (else the server derives every material from the transfer function);
 * `dispersion` (voxels, unless null) in the refractive mode; JPEG and `PREVIEW_SHADE_AT` for a `preview`; and
 * `surfaces`, the request's `style`, `isosurfaces` and `lighting` where they are not at their defaults
 * (surfaces.js, `surfaceFields`).
 */
export function renderBody({
  width,
  height,
  camera,
  mode,
  step,
  bands = null,
  points,
  dispersion = null,
  preview = false,
  surfaces = null,
}) {
  const body = { width, height, camera: cameraForRequest(camera), mode, step };
  if (bands !== null) body.bands = bands;
  if (preview) {
    body.format = "jpeg";
    body.quality = PREVIEW_JPEG_QUALITY;
  }
  if (Array.isArray(points) && points.length > 0) {
    body.transfer_function = toTransferFunction(points);
    if (mode !== "rgba") {
      const materials = toMaterials(points);
      if (materials) body.materials = materials;
    }
  }
  if (mode === "spectral_refractive" && dispersion !== null) body.dispersion_tolerance = dispersion;
  if (surfaces) {
    for (const key of ["style", "isosurfaces", "lighting"]) if (surfaces[key] !== undefined) body[key] = surfaces[key];
  }
  if (preview && mode !== "spectral_refractive") body.lighting = { ...(body.lighting ?? {}), shade_at: PREVIEW_SHADE_AT };
  return body;
}
