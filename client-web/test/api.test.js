// Unit tests of the API access: `node --test client-web/test/` (run by scripts/test), with a fake fetch.
import { test } from "node:test";
import assert from "node:assert/strict";

import { ApiError, apiError, getJson, PREVIEW_SHADE_AT, renderBody, renderFrame } from "../api.js";
import { BLEND, FROM_COLOUR } from "../tf-model.js";

const camera = { azimuth: 30, elevation: 20, distance: 2.5, target: [0, 0, 0] };
const points = [
  { value: 0, rgb: [0, 0, 0], alpha: 0, material: "air" },
  { value: 40, rgb: [0.8, 0.2, 0.1], alpha: 0.3, material: FROM_COLOUR },
  { value: 70, rgb: [0.9, 0.9, 0.8], alpha: 0.4, material: BLEND },
  { value: 100, rgb: [1, 1, 1], alpha: 0.8, material: "bone" },
];
const base = { width: 64, height: 48, camera, step: 0.5, points };

test("RGBA sends the editor's transfer function and no materials", () => {
  const body = renderBody({ ...base, mode: "rgba", bands: 16 });
  assert.deepEqual(body.transfer_function.points.map((p) => [p.value, p.alpha]), [
    [0, 0],
    [40, 0.3],
    [70, 0.4],
    [100, 0.8],
  ]);
  assert.equal(body.materials, undefined);
  assert.equal(body.bands, 16);
  assert.equal(body.format, undefined, "a full frame is PNG, the server's default");
  assert.deepEqual(body.camera, { azimuth_deg: 30, elevation_deg: 20, distance: 2.5, target: [0, 0, 0] });
});

test("spectral modes send the materials the points make; derived points go without a material", () => {
  for (const mode of ["spectral", "spectral_refractive"]) {
    const body = renderBody({ ...base, mode, dispersion: 1 });
    assert.deepEqual(body.materials, {
      points: [{ value: 0, material: "air" }, { value: 40 }, { value: 100, material: "bone" }],
    });
    assert.equal(body.transfer_function.points.length, 4);
    assert.equal(body.dispersion_tolerance, mode === "spectral_refractive" ? 1 : undefined);
    assert.equal(body.bands, undefined, "bands left to the server's default when not set");
  }
  // Without a library material the server derives every material from the transfer function.
  const derived = points.map((p) => ({ ...p, material: FROM_COLOUR }));
  assert.equal(renderBody({ ...base, points: derived, mode: "spectral" }).materials, undefined);
});

test("previews ask for JPEG", () => {
  const body = renderBody({ ...base, mode: "rgba", preview: true });
  assert.equal(body.format, "jpeg");
  assert.ok(body.quality >= 1 && body.quality <= 100);
});

test("previews are lit at the sample points, keeping the user's lighting; full frames and refraction at the midpoints", () => {
  const lighting = { specular: 0.4, light: { direction: [1, 1, 1], space: "view" } };
  for (const mode of ["rgba", "spectral"]) {
    const preview = renderBody({ ...base, mode, preview: true, surfaces: { lighting } });
    assert.deepEqual(preview.lighting, { ...lighting, shade_at: PREVIEW_SHADE_AT });
    assert.equal(renderBody({ ...base, mode, preview: true }).lighting.shade_at, PREVIEW_SHADE_AT);
    assert.deepEqual(renderBody({ ...base, mode, surfaces: { lighting } }).lighting, lighting);
    assert.equal(renderBody({ ...base, mode }).lighting, undefined);
  }
  const refractive = renderBody({ ...base, mode: "spectral_refractive", preview: true, surfaces: { lighting } });
  assert.deepEqual(refractive.lighting, lighting);
  assert.equal(lighting.shade_at, undefined, "the user's lighting is not changed in place");
});

test("the server's JSON errors become ApiErrors naming code and field; other bodies their text", () => {
  const e = apiError(422, "Unprocessable Entity", JSON.stringify({ error: { code: "out_of_range", message: "`bands` must be in 1..=64", field: "bands" } }));
  assert.ok(e instanceof ApiError);
  assert.deepEqual([e.status, e.code, e.field], [422, "out_of_range", "bands"]);
  assert.equal(String(e), "422 out_of_range: `bands` must be in 1..=64 (field bands)");
  const proxy = apiError(502, "Bad Gateway", "<html>upstream down</html>");
  assert.equal(String(proxy), "502 Bad Gateway: <html>upstream down</html>");
  assert.equal(proxy.field, null);
});

/** A fetch that answers `status` with `body` and `headers`, recording its calls. */
function fakeFetch(status, body, headers = {}) {
  const calls = [];
  const f = async (url, init) => {
    calls.push({ url, init });
    return new Response(body, { status, statusText: status === 200 ? "OK" : "Not Found", headers });
  };
  f.calls = calls;
  return f;
}

test("getJson parses answers and rejects errors", async () => {
  assert.deepEqual(await getJson("/x", fakeFetch(200, '{"a":1}')), { a: 1 });
  const err = await getJson("/x", fakeFetch(404, '{"error":{"code":"dataset_not_found","message":"no dataset `q`","field":"id"}}')).catch((e) => e);
  assert.ok(err instanceof ApiError);
  assert.equal(err.code, "dataset_not_found");
});

test("renderFrame posts to the dataset's path and reads the frame's headers", async () => {
  const f = fakeFetch(200, "PNG", {
    "x-render-time-ms": "12.5",
    "x-renderer": "cpu",
    "x-settings": '{"mode":"spectral","materials":"request"}',
    "x-cache": "hit",
  });
  const signal = new AbortController().signal;
  const r = await renderFrame("file:a b", { width: 1 }, signal, f);
  assert.equal(f.calls[0].url, "/api/v1/datasets/file%3Aa%20b/render");
  assert.equal(f.calls[0].init.method, "POST");
  assert.equal(f.calls[0].init.signal, signal);
  assert.deepEqual(JSON.parse(f.calls[0].init.body), { width: 1 });
  assert.equal(r.renderTimeMs, 12.5);
  assert.equal(r.renderer, "cpu");
  assert.deepEqual(r.settings, { mode: "spectral", materials: "request" });
  assert.equal(r.cacheHit, true);
  assert.equal(await r.blob.text(), "PNG");
});
