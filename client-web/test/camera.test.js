// Unit tests of the camera maths: `node --test client-web/test/` (run by scripts/test).
import { test } from "node:test";
import assert from "node:assert/strict";

import {
  DEFAULT_CAMERA,
  MAX_DISTANCE,
  MAX_ELEVATION,
  MIN_DISTANCE,
  basis,
  cameraForRequest,
  cameraFromSpec,
  defaultCamera,
  dragOrbit,
  extentMm,
  orbit,
  pan,
  wheelZoomFactor,
  wrapDegrees,
  zoom,
} from "../camera.js";

const close = (a, b, eps = 1e-9) => assert.ok(Math.abs(a - b) < eps, `${a} != ${b}`);

test("azimuth wraps into [0, 360) both ways", () => {
  const c = defaultCamera();
  assert.equal(orbit({ ...c, azimuth: 350 }, 20, 0).azimuth, 10);
  assert.equal(orbit({ ...c, azimuth: 10 }, -20, 0).azimuth, 350);
  assert.equal(orbit({ ...c, azimuth: 0 }, -720, 0).azimuth, 0);
  assert.equal(wrapDegrees(-1), 359);
  assert.equal(wrapDegrees(360), 0);
});

test("elevation stops short of the poles, which the server refuses", () => {
  const c = defaultCamera();
  assert.equal(orbit(c, 0, 500).elevation, MAX_ELEVATION);
  assert.equal(orbit(c, 0, -500).elevation, -MAX_ELEVATION);
  assert.ok(MAX_ELEVATION < 90);
  assert.equal(orbit(c, 0, 5).elevation, c.elevation + 5);
});

test("moves return a new camera and leave the old one as it was", () => {
  const c = defaultCamera();
  const before = structuredClone(c);
  const moved = pan(orbit(zoom(c, 2), 10, 10), 5, 5, { extentMm: 100, viewHeightPx: 500 });
  assert.deepEqual(c, before);
  assert.notDeepEqual(moved, before);
  // The frozen default is never handed out.
  assert.notEqual(defaultCamera().target, DEFAULT_CAMERA.target);
});

test("a drag to the right turns the azimuth down, a drag down raises the elevation", () => {
  const c = defaultCamera();
  const d = dragOrbit(c, 10, 5);
  close(d.azimuth, c.azimuth - 4);
  close(d.elevation, c.elevation + 2);
});

test("zoom multiplies the distance within its limits and ignores nonsense factors", () => {
  const c = defaultCamera();
  close(zoom(c, 2).distance, 5);
  assert.equal(zoom(c, 1e9).distance, MAX_DISTANCE);
  assert.equal(zoom(c, 1e-9).distance, MIN_DISTANCE);
  for (const f of [0, -1, NaN, Infinity]) assert.equal(zoom(c, f).distance, c.distance);
  // Wheel: down (positive) moves away, lines count as 16 pixels.
  assert.ok(wheelZoomFactor(100) > 1 && wheelZoomFactor(-100) < 1);
  close(wheelZoomFactor(3, 1), wheelZoomFactor(48, 0));
});

test("the orbit basis is orthonormal, looks at the target and matches the server's convention", () => {
  for (const [azimuth, elevation] of [
    [0, 0],
    [30, 20],
    [200, -60],
  ]) {
    const { forward, up, right } = basis({ ...defaultCamera(), azimuth, elevation });
    const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    for (const v of [forward, up, right]) close(dot(v, v), 1);
    close(dot(forward, up), 0);
    close(dot(forward, right), 0);
    close(dot(up, right), 0);
  }
  // Azimuth 0, elevation 0: the eye is on +z looking down -z, right is +x.
  const { forward, right } = basis({ ...defaultCamera(), azimuth: 0, elevation: 0 });
  assert.deepEqual(forward.map((v) => Math.round(v) + 0), [0, 0, -1]);
  assert.deepEqual(right.map((v) => Math.round(v) + 0), [1, 0, 0]);
});

test("pan moves the target across the image plane by the view's mm per pixel", () => {
  const c = { ...defaultCamera(), azimuth: 0, elevation: 0, distance: 2 };
  const extent = 100;
  const height = 400;
  const p = pan(c, -10, 0, { extentMm: extent, viewHeightPx: height });
  // Dragging left by 10 px moves the target right (+x) by 10 px' worth of mm at the target's depth.
  const mmPerPx = (2 * 2 * extent * Math.tan(Math.PI / 12)) / height;
  close(p.target[0], 10 * mmPerPx);
  close(p.target[1], 0);
  close(p.target[2], 0);
  const up = pan(c, 0, 10, { extentMm: extent, viewHeightPx: height });
  close(up.target[1], 10 * mmPerPx);
});

test("a dataset's largest side and its default camera", () => {
  assert.equal(extentMm({ dims: [256, 256, 225], spacing: [0.5, 0.5, 2] }), 450);
  assert.equal(extentMm(null), 1);
  assert.deepEqual(cameraFromSpec({ azimuth_deg: 400, elevation_deg: 95, distance: 2.2 }), {
    azimuth: 40,
    elevation: MAX_ELEVATION,
    distance: 2.2,
    target: [0, 0, 0],
  });
  // The look-at form and nothing at all give the default.
  assert.deepEqual(cameraFromSpec({ eye: [1, 2, 3], target: [0, 0, 0], up: [0, 1, 0] }), defaultCamera());
  assert.deepEqual(cameraFromSpec(undefined), defaultCamera());
});

test("the request's camera is rounded, so that the same view gives the same body", () => {
  const a = cameraForRequest({ azimuth: 30.0000001, elevation: 19.999999, distance: 2.50004, target: [0.001, 0, 0] });
  const b = cameraForRequest({ azimuth: 30, elevation: 20, distance: 2.5, target: [0, 0, 0] });
  assert.deepEqual(a, b);
  assert.deepEqual(Object.keys(b).sort(), ["azimuth_deg", "distance", "elevation_deg", "target"]);
});
