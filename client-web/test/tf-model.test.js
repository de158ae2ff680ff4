// Unit tests of the transfer-function editor's model: `node --test client-web/test/` (run by scripts/test).
import { test } from "node:test";
import assert from "node:assert/strict";

import {
  BLEND,
  FROM_COLOUR,
  MAX_POINTS,
  addPoint,
  alphaToY,
  editorDomain,
  evaluate,
  formatValue,
  fromSpecs,
  hexToLinear,
  histogramBars,
  hitPoint,
  linearToHex,
  movePoint,
  removePoint,
  toMaterials,
  toTransferFunction,
  updatePoint,
  valueToX,
  xToValue,
  yToAlpha,
} from "../tf-model.js";

const close = (a, b, eps = 1e-9) => assert.ok(Math.abs(a - b) < eps, `${a} != ${b}`);
const pt = (value, alpha, material = FROM_COLOUR, rgb = [0.5, 0.5, 0.5]) => ({ value, rgb, alpha, material });
const domain = [0, 100];

test("the transfer function is linear between points and constant beyond them", () => {
  const points = [pt(10, 0, FROM_COLOUR, [0, 0, 0]), pt(30, 0.4, FROM_COLOUR, [1, 0.5, 0])];
  assert.deepEqual(evaluate(points, 0), { rgb: [0, 0, 0], alpha: 0 });
  const mid = evaluate(points, 20);
  close(mid.alpha, 0.2);
  assert.deepEqual(mid.rgb, [0.5, 0.25, 0]);
  assert.deepEqual(evaluate(points, 99), { rgb: [1, 0.5, 0], alpha: 0.4 });
});

test("an added point sits on the curve, sorted in, and the original points are left alone", () => {
  const points = [pt(0, 0), pt(100, 0.5)];
  const { points: out, index } = addPoint(points, 50, domain);
  assert.equal(index, 1);
  assert.deepEqual(
    out.map((p) => p.value),
    [0, 50, 100],
  );
  close(out[1].alpha, 0.25);
  assert.equal(points.length, 2);
  // With a clicked opacity, clamped to [0, 1]; the value clamped to the domain.
  const clicked = addPoint(points, 500, domain, 7);
  assert.equal(clicked.points[clicked.index].value, 100);
  assert.equal(clicked.points[clicked.index].alpha, 1);
});

test("a new point blends its neighbours' materials where some point has a library material", () => {
  assert.equal(addPoint([pt(0, 0), pt(100, 1)], 50, domain).points[1].material, FROM_COLOUR);
  const named = [pt(0, 0, "air"), pt(100, 1, "bone")];
  assert.equal(addPoint(named, 50, domain).points[1].material, BLEND);
});

test("the editor holds at most the server's number of points", () => {
  const many = Array.from({ length: MAX_POINTS }, (_, i) => pt(i, 0));
  const r = addPoint(many, 3.5, [0, 1000]);
  assert.equal(r.index, -1);
  assert.equal(r.points.length, MAX_POINTS);
});

test("a point moved past its neighbour is sorted in, and its index follows it", () => {
  const points = [pt(0, 0), pt(40, 0.2), pt(60, 0.3), pt(100, 1)];
  const r = movePoint(points, 1, { value: 80, alpha: 0.9 }, domain);
  assert.deepEqual(
    r.points.map((p) => p.value),
    [0, 60, 80, 100],
  );
  assert.equal(r.index, 2);
  assert.equal(r.points[2].alpha, 0.9);
  // Clamped to the domain and to [0, 1].
  const far = movePoint(points, 1, { value: -50, alpha: -3 }, domain);
  assert.equal(far.points[far.index].value, 0);
  assert.equal(far.points[far.index].alpha, 0);
  // Equal values keep their order (a step), the moved point lands after the one already there.
  const step = movePoint(points, 2, { value: 40 }, domain);
  assert.deepEqual(
    step.points.map((p) => p.alpha),
    [0, 0.2, 0.3, 1],
  );
  assert.equal(step.index, 2);
  assert.equal(points[1].value, 40, "the input changed");
});

test("colour, material and deletion; the last point stays", () => {
  const points = [pt(0, 0), pt(100, 1)];
  const coloured = updatePoint(points, 1, { rgb: [2, -1, NaN], material: "bone" });
  assert.deepEqual(coloured[1].rgb, [2, 0, 0]);
  assert.equal(coloured[1].material, "bone");
  assert.equal(points[1].material, FROM_COLOUR);
  const r = removePoint(points, 1);
  assert.equal(r.points.length, 1);
  assert.equal(r.index, 0);
  assert.deepEqual(removePoint(r.points, 0), { points: r.points, index: -1 });
});

test("the transfer function sent is the editor's points", () => {
  const points = [pt(0, 0, "air", [0, 0, 0]), pt(50, 0.5, BLEND, [1, 0, 0])];
  assert.deepEqual(toTransferFunction(points), {
    points: [
      { value: 0, rgb: [0, 0, 0], alpha: 0 },
      { value: 50, rgb: [1, 0, 0], alpha: 0.5 },
    ],
  });
});

test("materials: none without a library material; else named points, derived ones without a material, blends left out", () => {
  assert.equal(toMaterials([pt(0, 0), pt(50, 0.5, BLEND)]), null);
  const points = [pt(0, 0, "air"), pt(20, 0.1, FROM_COLOUR), pt(40, 0.2, BLEND), pt(60, 0.3, "bone"), pt(60, 0.5, "blue-glass")];
  assert.deepEqual(toMaterials(points), {
    points: [{ value: 0, material: "air" }, { value: 20 }, { value: 60, material: "bone" }],
  });
});

test("a loaded transfer function with a material map sends back the same map and transfer function", () => {
  const tf = {
    points: [
      { value: 0, rgb: [0, 0, 0], alpha: 0 },
      { value: 0.35, rgb: [0.9, 0.6, 0.5], alpha: 0.05 },
      { value: 1, rgb: [1, 1, 1], alpha: 0.1 },
    ],
  };
  const materials = {
    points: [
      { value: 0, material: "air" },
      { value: 0.5, material: "haemoglobin" },
      { value: 1, material: "bone" },
    ],
  };
  const points = fromSpecs(tf, materials);
  assert.deepEqual(
    points.map((p) => [p.value, p.material]),
    [
      [0, "air"],
      [0.35, BLEND],
      [0.5, "haemoglobin"],
      [1, "bone"],
    ],
  );
  assert.deepEqual(toMaterials(points), materials);
  // The added point lies on the transfer function: it evaluates the same everywhere.
  const sent = toTransferFunction(points).points;
  for (const v of [0, 0.2, 0.4, 0.5, 0.7, 1]) {
    const a = evaluate(tf.points, v);
    const b = evaluate(sent, v);
    close(a.alpha, b.alpha, 1e-12);
    a.rgb.forEach((c, i) => close(c, b.rgb[i], 1e-12));
  }
  // Without materials (or with inline ones only) every point is derived from its colour.
  assert.ok(fromSpecs(tf, null).every((p) => p.material === FROM_COLOUR));
  assert.ok(fromSpecs(tf, { points: [{ value: 0, material: { k: [1], s: [1] } }] }).every((p) => p.material === FROM_COLOUR));
  // Unsorted input is sorted, and bad numbers are cleaned.
  const messy = fromSpecs({ points: [{ value: 5, rgb: [1], alpha: 4 }, { value: 1, rgb: [0, 0, 0], alpha: 0 }, { value: NaN }] });
  assert.deepEqual(
    messy.map((p) => [p.value, p.alpha, p.rgb.length]),
    [
      [1, 0, 3],
      [5, 1, 3],
    ],
  );
});

test("the domain covers the data and every point, and is never empty", () => {
  assert.deepEqual(editorDomain([-1024, 2000], [pt(-1000, 0), pt(3000, 1)]), [-1024, 3000]);
  assert.deepEqual(editorDomain([0, 1], []), [0, 1]);
  assert.deepEqual(editorDomain([5, 5], []), [4.5, 5.5]);
  assert.deepEqual(editorDomain(undefined, []), [0, 1]);
});

test("canvas coordinates: value across, opacity up on a square-root scale, both ways", () => {
  close(valueToX(25, domain), 0.25);
  close(xToValue(0.25, domain), 25);
  assert.equal(xToValue(2, domain), 100);
  close(alphaToY(0.04), 0.2);
  close(yToAlpha(alphaToY(0.3)), 0.3);
  assert.equal(yToAlpha(-1), 0);
  assert.equal(alphaToY(2), 1);
});

test("hit testing picks the nearest point within the radius", () => {
  const points = [pt(0, 0), pt(50, 0.25), pt(52, 0.25)];
  assert.equal(hitPoint(points, 0.515, 0.5, domain, 1, 0.05), 2);
  assert.equal(hitPoint(points, 0.505, 0.5, domain, 1, 0.05), 1);
  assert.equal(hitPoint(points, 0.8, 0.9, domain, 1, 0.05), -1);
});

test("histogram bars: placed over the data's range within the domain, heights on a log scale", () => {
  const bars = histogramBars([1000, 0, 9], [0, 30], [0, 60]);
  assert.equal(bars.length, 3);
  close(bars[0].x0, 0);
  close(bars[2].x1, 0.5);
  assert.equal(bars[0].height, 1);
  assert.equal(bars[1].height, 0);
  close(bars[2].height, Math.log(10) / Math.log(1001));
  assert.deepEqual(histogramBars([], [0, 1], domain), []);
  assert.deepEqual(histogramBars([0, 0], [0, 1], domain), []);
  assert.deepEqual(histogramBars(undefined, undefined, domain), []);
});

test("colours: linear sRGB to the picker's hex and back", () => {
  assert.equal(linearToHex([0, 1, 0.2158605]), "#00ff80");
  assert.equal(linearToHex([2, -1, NaN]), "#ff0000");
  for (const hex of ["#000000", "#ffffff", "#3a7bd5", "#808080"]) assert.equal(linearToHex(hexToLinear(hex)), hex);
  close(hexToLinear("#808080")[0], 0.2158605, 1e-6);
  assert.equal(hexToLinear("red"), null);
});

test("values are labelled briefly", () => {
  assert.equal(formatValue(3071), "3071");
  assert.equal(formatValue(0.123456), "0.1235");
  assert.equal(formatValue(-1024.5), "-1025");
  assert.equal(formatValue(1e-5), "1.00e-5");
  assert.equal(formatValue(NaN), "-");
});
