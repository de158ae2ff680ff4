// Preview planning: how much to cut a preview's pixels, step and bands so that previews reach the screen at the
// target rate, chosen from the measured cost of this dataset's recent frames. No DOM: unit-tested under Node's
// built-in test runner (client-web/test/).

/** Time a preview may take from request to screen: 10 previews per second with 15% to spare for the estimates' error. */
export const PREVIEW_TARGET_MS = 85;
/** A preview has at most a quarter of the view's pixels (each side halved)... */
export const MIN_DIVISOR = 2;
/** ...and at least 1/256 of them (each side cut by 16). */
export const MAX_DIVISOR = 16;
/** Previews sample at twice the frame's step; at four times when even the smallest preview would be too slow. */
export const STEP_FACTORS = [2, 4];
/** The server's largest step (mm). */
export const MAX_STEP = 16;
/** Spectral previews use at most this many bands (8 bands: mean CIEDE2000 about 1 against 31, docs/benchmarks.md). */
export const PREVIEW_BANDS = 8;
/** Weight of the newest measurement in the running cost estimates. */
const SMOOTHING = 0.5;

/** Work of a frame in the cost model's unit: pixels times samples per mm of ray. */
export function workUnits(width, height, step) {
  return (width * height) / step;
}

/**
 * Running estimates of render cost (ms per work unit, per key: dataset, mode, bands, renderer) and of the fixed
 * overhead of a request (network, encoding, decoding, drawing).
 */
export class CostModel {
  constructor() {
    this.msPerUnit = new Map();
    this.overheadMs = 20;
  }

  /** Records a rendered frame: `renderMs` as the server reports it, `roundTripMs` from request to screen. */
  record(key, units, renderMs, roundTripMs) {
    if (!(units > 0) || !Number.isFinite(renderMs) || renderMs <= 0) return; // e.g. a cache hit
    const cost = renderMs / units;
    const old = this.msPerUnit.get(key);
    this.msPerUnit.set(key, old === undefined ? cost : old + SMOOTHING * (cost - old));
    if (Number.isFinite(roundTripMs) && roundTripMs >= renderMs) {
      this.overheadMs += SMOOTHING * (roundTripMs - renderMs - this.overheadMs);
    }
  }

  /** The estimate for `key`, else for any of `fallbacks` (a dearer setting bounds a cheaper one), else undefined. */
  estimate(key, ...fallbacks) {
    for (const k of [key, ...fallbacks]) {
      const v = this.msPerUnit.get(k);
      if (v !== undefined) return v;
    }
    return undefined;
  }
}

/**
 * The preview of a `width` x `height` frame at `step` mm with `bands` bands (null: the server's default, 31),
 * for a mode that is `spectral` or not, given the estimated cost (`msPerUnit`, undefined when nothing is measured
 * yet) and request overhead: the largest preview predicted to arrive within `targetMs`, never more than a quarter
 * of the pixels. Returns { width, height, step, bands, divisor, predictedMs }.
 */
export function planPreview(
  { width, height, step, bands, spectral },
  msPerUnit,
  overheadMs = 0,
  targetMs = PREVIEW_TARGET_MS,
) {
  const previewBands = spectral ? Math.min(bands ?? 31, PREVIEW_BANDS) : bands;
  const budget = Math.max(1, targetMs - Math.max(0, overheadMs));
  let plan = null;
  for (const factor of STEP_FACTORS) {
    const s = Math.min(MAX_STEP, step * factor);
    let divisor = MIN_DIVISOR;
    if (msPerUnit !== undefined) {
      // ms = msPerUnit * (width / d) * (height / d) / s  =>  d = sqrt(msPerUnit * width * height / (s * budget))
      const needed = Math.sqrt((msPerUnit * width * height) / (s * budget));
      divisor = Math.min(MAX_DIVISOR, Math.max(MIN_DIVISOR, needed));
    }
    const w = Math.max(1, Math.round(width / divisor));
    const h = Math.max(1, Math.round(height / divisor));
    const predictedMs = msPerUnit === undefined ? undefined : msPerUnit * workUnits(w, h, s) + overheadMs;
    plan = { width: w, height: h, step: s, bands: previewBands, divisor, predictedMs };
    if (predictedMs === undefined || predictedMs <= targetMs) break;
  }
  return plan;
}
