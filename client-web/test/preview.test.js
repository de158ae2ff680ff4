// Unit tests of the preview planner: `node --test client-web/test/` (run by scripts/test).
import { test } from "node:test";
import assert from "node:assert/strict";

import {
  CostModel,
  MAX_DIVISOR,
  MIN_DIVISOR,
  PREVIEW_BANDS,
  PREVIEW_TARGET_MS,
  planPreview,
  workUnits,
} from "../preview.js";

const view = { width: 920, height: 757, step: 0.5, bands: 16, spectral: false };

test("without a measurement a preview is a quarter of the pixels at twice the step", () => {
  const p = planPreview(view, undefined);
  assert.equal(p.divisor, MIN_DIVISOR);
  assert.deepEqual([p.width, p.height, p.step], [460, 379, 1]);
  assert.equal(p.predictedMs, undefined);
});

test("a cheap scene keeps the quarter-pixel preview", () => {
  // 1 ms for the whole full frame: far under budget.
  const msPerUnit = 1 / workUnits(920, 757, 0.5);
  const p = planPreview(view, msPerUnit);
  assert.equal(p.divisor, MIN_DIVISOR);
});

test("a dear scene gets the preview that fits the budget", () => {
  // A full frame took 3 s: the preview must be about 3000 / 100 * 2 (step) = 60x cheaper in pixels.
  const msPerUnit = 3000 / workUnits(920, 757, 0.5);
  const p = planPreview(view, msPerUnit, 20);
  assert.ok(p.divisor > MIN_DIVISOR && p.divisor < MAX_DIVISOR, JSON.stringify(p));
  assert.ok(p.predictedMs <= PREVIEW_TARGET_MS * 1.05, JSON.stringify(p));
  // The largest such preview: one pixel more per side would be over budget.
  const bigger = msPerUnit * workUnits(p.width + 2, p.height + 2, p.step) + 20;
  assert.ok(bigger > PREVIEW_TARGET_MS * 0.95, `${bigger}`);
});

test("when even the smallest preview is too slow the step grows, and the divisor stops at its cap", () => {
  const msPerUnit = 600000 / workUnits(920, 757, 0.5); // 10 minutes a frame
  const p = planPreview(view, msPerUnit, 20);
  assert.equal(p.divisor, MAX_DIVISOR);
  assert.equal(p.step, 2); // 4x the step
  assert.ok(p.width >= 1 && p.height >= 1);
});

test("spectral previews use at most PREVIEW_BANDS bands; RGBA keeps its setting", () => {
  assert.equal(planPreview({ ...view, spectral: true, bands: 31 }, undefined).bands, PREVIEW_BANDS);
  assert.equal(planPreview({ ...view, spectral: true, bands: 4 }, undefined).bands, 4);
  assert.equal(planPreview({ ...view, spectral: true, bands: null }, undefined).bands, PREVIEW_BANDS);
  assert.equal(planPreview(view, undefined).bands, 16);
});

test("the step never exceeds the server's maximum", () => {
  const p = planPreview({ ...view, step: 12 }, 1e9);
  assert.ok(p.step <= 16);
});

test("the cost model averages measurements, ignores cache hits and falls back to a dearer key", () => {
  const m = new CostModel();
  assert.equal(m.estimate("a"), undefined);
  m.record("full", 1000, 100, 130);
  assert.equal(m.estimate("full"), 0.1);
  assert.equal(m.estimate("preview", "full"), 0.1);
  m.record("full", 1000, 300, 330);
  assert.equal(m.estimate("full"), 0.2);
  m.record("full", 1000, 0, 5); // a cache hit: no render time
  m.record("full", 1000, NaN, 5);
  assert.equal(m.estimate("full"), 0.2);
  assert.ok(m.overheadMs > 20 && m.overheadMs < 30, `${m.overheadMs}`);
});
