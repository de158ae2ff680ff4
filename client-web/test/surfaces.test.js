// Unit tests of the style, isosurface and lighting controls' model: `node --test client-web/test/`.
import { test } from "node:test";
import assert from "node:assert/strict";

import * as sf from "../surfaces.js";
import { renderBody } from "../api.js";
import { FROM_COLOUR } from "../tf-model.js";

const close = (a, b, eps = 1e-9) => assert.ok(Math.abs(a - b) <= eps, `${a} is not ${b}`);
const closeAll = (a, b, eps = 1e-6) => {
  assert.equal(a.length, b.length);
  a.forEach((v, i) => close(v, b[i], eps));
};

const head = {
  id: "head",
  builtin: true,
  data_range: [0, 1],
  value_range: [0, 1],
  // As the server lists them: f32 values written as f64.
  default_isosurfaces: [
    { value: 0.6000000238418579, rgb: [1, 0.949999988079071, 0.8500000238418579], alpha: 0.3499999940395355, material: "bone" },
    { value: 0.25, rgb: [0.800000011920929, 0.3499999940395355, 0.30000001192092896], alpha: 0.8999999761581421, material: "soft-tissue" },
  ],
};
const upload = {
  id: "ds-1",
  builtin: false,
  data_range: [-1000, 1200],
  default_isosurfaces: [{ value: -500, rgb: [0.5, 0.5, 0.5], alpha: 1 }],
};
const points = [
  { value: -1000, rgb: [0, 0, 0], alpha: 0, material: FROM_COLOUR },
  { value: 40, rgb: [0.8, 0.3, 0.2], alpha: 0.05, material: FROM_COLOUR },
  { value: 1200, rgb: [1, 1, 0.9], alpha: 0.9, material: FROM_COLOUR },
];

test("every mode takes every style, the refractive one too (its surfaces are found along the refracted paths)", () => {
  for (const mode of ["rgba", "spectral", "spectral_refractive"]) {
    assert.equal(sf.surfaceStylesAllowed(mode), true, mode);
    for (const style of sf.STYLES) assert.equal(sf.effectiveStyle(style, mode), style, `${style} in ${mode}`);
  }
  assert.equal(sf.effectiveStyle("bogus", "rgba"), "volume");
  // An unknown mode is still refused the surface styles.
  assert.equal(sf.surfaceStylesAllowed("bogus"), false);
  assert.equal(sf.effectiveStyle("isosurface", "bogus"), "volume");
  assert.equal(sf.surfaceFields({ style: "isosurface", mode: "spectral_refractive", isosurfaces: [] }).style, "isosurface");
  assert.equal(sf.surfaceFields({ style: "mixed", mode: "spectral_refractive", isosurfaces: [] }).style, "mixed");
});

test("a built-in's default isosurfaces are its own, whatever the transfer function", () => {
  const d = sf.defaultIsosurfaces(head, points);
  assert.equal(d.length, 2);
  assert.equal(d[0].material, "bone");
  close(d[0].value, 0.6000000238418579);
  close(d[1].alpha, 0.8999999761581421);
  // Copies: editing them leaves the metadata alone.
  d[0].rgb[0] = 0;
  assert.equal(head.default_isosurfaces[0].rgb[0], 1);
});

test("an upload's default isosurface is where the editor's transfer function turns visible, opaque, in its colour", () => {
  assert.deepEqual(sf.defaultIsosurfaces(upload, points), [{ value: 40, rgb: [0.8, 0.3, 0.2], alpha: 1, material: null }]);
  // Nothing visible: the middle of the data, grey.
  const clear = points.map((p) => ({ ...p, alpha: 0 }));
  assert.deepEqual(sf.defaultIsosurfaces(upload, clear), [{ value: 100, rgb: [0.9, 0.9, 0.9], alpha: 1, material: null }]);
  // No points at all: the dataset's listed defaults (those of its default transfer function).
  assert.deepEqual(sf.defaultIsosurfaces(upload, []), [{ value: -500, rgb: [0.5, 0.5, 0.5], alpha: 1, material: null }]);
  // A colour brighter than 1 (a transfer function may have one) is clamped to what an isosurface takes.
  const bright = [{ value: 3, rgb: [2, 0.5, 0], alpha: 1, material: FROM_COLOUR }];
  assert.deepEqual(sf.defaultIsosurfaces(upload, bright)[0].rgb, [1, 0.5, 0]);
});

test("at the dataset's defaults no isosurfaces are sent; any edit sends them all", () => {
  for (const mode of ["rgba", "spectral"]) {
    const d = sf.defaultIsosurfaces(head, points);
    assert.equal(sf.isosurfacesRequest(d, sf.defaultIsosurfaces(head, points), mode), null, mode);
    const moved = sf.updateIsosurface(d, 1, { value: 0.3 });
    const sent = sf.isosurfacesRequest(moved, d, mode);
    assert.equal(sent.length, 2, mode);
    assert.equal(sent[1].value, 0.3);
    close(sent[0].alpha, 0.35, 1e-6);
    // Materials only in the spectral modes.
    assert.equal(sent[0].material, mode === "rgba" ? undefined : "bone", mode);
  }
  // A material alone changes nothing in RGBA, but is sent in the spectral modes.
  const d = sf.defaultIsosurfaces(head, points);
  const other = sf.updateIsosurface(d, 0, { material: "soft-tissue" });
  assert.equal(sf.isosurfacesRequest(other, d, "rgba"), null);
  assert.equal(sf.isosurfacesRequest(other, d, "spectral")[0].material, "soft-tissue");
  // One surface fewer is an edit.
  assert.equal(sf.isosurfacesRequest(sf.removeIsosurface(d, 0).isosurfaces, d, "rgba").length, 1);
});

test("a surface's fields at the server's defaults are left out", () => {
  assert.deepEqual(sf.isosurfaceSpec({ value: 5, rgb: [0.9, 0.9, 0.9], alpha: 1, material: null }, "spectral"), { value: 5 });
  assert.deepEqual(sf.isosurfaceSpec({ value: 5, rgb: [0.2, 0.9, 0.9], alpha: 0.5, material: "bone" }, "spectral"), {
    value: 5,
    rgb: [0.2, 0.9, 0.9],
    alpha: 0.5,
    material: "bone",
  });
});

test("surfaces are added in the widest gap, up to four, and the last one stays", () => {
  const domain = [0, 100];
  let isos = [{ value: 20, rgb: [1, 1, 1], alpha: 1, material: null }];
  const ramp = [
    { value: 0, rgb: [0, 0, 0], alpha: 0, material: null },
    { value: 100, rgb: [1, 0.5, 0], alpha: 1, material: null },
  ];
  const s = sf.newIsosurface(isos, domain, ramp);
  assert.equal(s.value, 60); // the gap 20..100
  closeAll(s.rgb, [0.6, 0.3, 0]);
  assert.equal(s.alpha, 1);
  for (let i = 0; i < 3; i++) {
    const added = sf.addIsosurface(isos, sf.newIsosurface(isos, domain, ramp));
    assert.equal(added.index, isos.length);
    isos = added.isosurfaces;
  }
  assert.equal(isos.length, sf.MAX_ISOSURFACES);
  assert.equal(sf.newIsosurface(isos, domain, ramp), null);
  assert.equal(sf.addIsosurface(isos, s).index, -1);
  let removed = sf.removeIsosurface(isos, 3);
  assert.equal(removed.index, 2);
  assert.equal(removed.isosurfaces.length, 3);
  removed = sf.removeIsosurface([isos[0]], 0);
  assert.equal(removed.index, -1, "the last surface cannot go");
});

test("updates clamp to what the API takes and leave the other surfaces and the input alone", () => {
  const isos = [
    { value: 1, rgb: [0.5, 0.5, 0.5], alpha: 1, material: null },
    { value: 2, rgb: [0.5, 0.5, 0.5], alpha: 1, material: "bone" },
  ];
  const out = sf.updateIsosurface(isos, 1, { alpha: 2, rgb: [1.5, -1, NaN], material: "" });
  assert.deepEqual(out[1], { value: 2, rgb: [1, 0, 0], alpha: 1, material: null });
  assert.deepEqual(out[0], isos[0]);
  assert.equal(isos[1].material, "bone");
  assert.equal(sf.updateIsosurface(isos, 0, { value: NaN })[0].value, 1);
});

test("the iso-value slider covers the data and every surface", () => {
  assert.deepEqual(sf.isoDomain({ data_range: [0, 10] }, [{ value: 12 }]), [0, 12]);
  assert.deepEqual(sf.isoDomain({ data_range: [0, 10] }, [{ value: 5 }]), [0, 10]);
});

test("directions from angles: view space x right, y up, z toward the viewer", () => {
  assert.deepEqual(sf.directionFromAngles(0, 0), [0, 0, 1]);
  assert.deepEqual(sf.directionFromAngles(90, 0), [1, 0, 0]);
  assert.deepEqual(sf.directionFromAngles(-90, 0), [-1, 0, 0]);
  assert.deepEqual(sf.directionFromAngles(0, 90), [0, 1, 0]);
  assert.deepEqual(sf.directionFromAngles(180, 0), [0, 0, -1]);
  const ul = sf.directionFromAngles(-45, 45);
  closeAll(ul, [-0.5, Math.SQRT1_2, 0.5]);
  close(Math.hypot(...ul), 1, 1e-6);
  // The camera's convention (shared/src/camera.rs): the offset of an eye at (30, 20).
  const a = (30 * Math.PI) / 180;
  const e = (20 * Math.PI) / 180;
  closeAll(sf.directionFromAngles(30, 20), [Math.cos(e) * Math.sin(a), Math.sin(e), Math.cos(e) * Math.cos(a)]);
  // And back.
  const back = sf.anglesFromDirection(sf.directionFromAngles(-120, 33));
  close(back.azimuth, -120, 1e-4);
  close(back.elevation, 33, 1e-4);
  assert.equal(sf.anglesFromDirection([0, 0, 0]), null);
});

test("light presets set the angles; other angles are custom", () => {
  const l = sf.defaultLighting().light;
  assert.equal(sf.lightPreset(l), "headlight");
  const ur = sf.withLightPreset(l, "upper-right");
  assert.deepEqual([ur.headlight, ur.azimuth, ur.elevation], [false, 45, 45]);
  assert.equal(sf.lightPreset(ur), "upper-right");
  assert.equal(sf.lightPreset({ ...ur, azimuth: 44 }), "custom");
  assert.equal(sf.lightPreset(sf.withLightPreset(ur, "side")), "side");
  const custom = sf.withLightPreset({ ...ur, azimuth: 10 }, "custom");
  assert.deepEqual([custom.headlight, custom.azimuth, custom.elevation], [false, 10, 45]);
  assert.equal(sf.withLightPreset(custom, "headlight").headlight, true);
  assert.equal(l.headlight, true, "the input is left alone");
});

test("lighting at the defaults sends nothing; each change sends only itself", () => {
  // The server's defaults (server/src/api/openapi.rs, Lighting): VTK's, under a white headlight.
  assert.deepEqual({ ...sf.LIGHTING_DEFAULTS }, { ambient: 0.1, diffuse: 0.7, specular: 0.2, shininess: 10 });
  assert.deepEqual([...sf.SURFACE_RGB], [0.9, 0.9, 0.9]);
  const l = sf.defaultLighting();
  assert.deepEqual([l.shadows, l.light.headlight, l.light.space, ...l.light.rgb], [false, true, "view", 1, 1, 1]);
  assert.equal(sf.lightingRequest(l, "volume"), null);
  assert.equal(sf.lightingRequest(l, "isosurface"), null);
  assert.deepEqual(sf.lightingRequest({ ...l, specular: 0.5 }, "volume"), { specular: 0.5 });
  assert.deepEqual(sf.lightingRequest({ ...l, ambient: 0.3, shininess: 40 }, "mixed"), { ambient: 0.3, shininess: 40 });
  // Shadows only for the surface styles.
  assert.equal(sf.lightingRequest({ ...l, shadows: true }, "volume"), null);
  assert.deepEqual(sf.lightingRequest({ ...l, shadows: true }, "isosurface"), { shadows: true });
  // A directional light, in view space by default, and in world space.
  const side = { ...l, light: sf.withLightPreset(l.light, "side") };
  assert.deepEqual(sf.lightingRequest(side, "volume"), { light: { direction: [1, 0, 0] } });
  const world = { ...side, light: { ...side.light, space: "world" } };
  assert.deepEqual(sf.lightingRequest(world, "volume"), { light: { direction: [1, 0, 0], space: "world" } });
  // The headlight has no direction, so its space is not sent.
  assert.equal(sf.lightingRequest({ ...l, light: { ...l.light, space: "world" } }, "volume"), null);
  // A coloured light.
  assert.deepEqual(sf.lightingRequest({ ...l, light: { ...l.light, rgb: [1, 0.5, 0.25] } }, "volume"), {
    light: { rgb: [1, 0.5, 0.25] },
  });
});

test("the request's surface fields: style, isosurfaces and lighting as the controls show them", () => {
  const isosurfaces = sf.defaultIsosurfaces(head, points);
  const defaults = sf.defaultIsosurfaces(head, points);
  const lighting = sf.defaultLighting();
  assert.deepEqual(sf.surfaceFields({ style: "volume", mode: "rgba", isosurfaces, defaults, lighting }), {});
  assert.deepEqual(sf.surfaceFields({ style: "isosurface", mode: "rgba", isosurfaces, defaults, lighting }), {
    style: "isosurface",
  });
  const moved = sf.updateIsosurface(isosurfaces, 0, { value: 0.7 });
  const shadowed = { ...lighting, shadows: true, light: sf.withLightPreset(lighting.light, "upper-left") };
  const f = sf.surfaceFields({ style: "mixed", mode: "spectral", isosurfaces: moved, defaults, lighting: shadowed });
  assert.equal(f.style, "mixed");
  assert.equal(f.isosurfaces[0].value, 0.7);
  assert.equal(f.isosurfaces[0].material, "bone");
  assert.equal(f.lighting.shadows, true);
  closeAll(f.lighting.light.direction, [-0.5, Math.SQRT1_2, 0.5]);
  // The refractive mode, whatever the materials' indices (the head's bone and a glass alike): the style, the edited
  // isosurfaces (with their materials) and the shadows are sent as in the other modes, with the rest of the lighting.
  for (const material of ["bone", "bk7"]) {
    const glass = sf.updateIsosurface(moved, 0, { material });
    const r = sf.surfaceFields({
      style: "mixed",
      mode: "spectral_refractive",
      isosurfaces: glass,
      defaults,
      lighting: { ...shadowed, diffuse: 0.5 },
    });
    assert.equal(r.style, "mixed", material);
    assert.equal(r.isosurfaces.length, 2, material);
    assert.equal(r.isosurfaces[0].value, 0.7, material);
    assert.equal(r.isosurfaces[0].material, material);
    assert.equal(r.lighting.shadows, true, material);
    assert.equal(r.lighting.diffuse, 0.5, material);
    closeAll(r.lighting.light.direction, [-0.5, Math.SQRT1_2, 0.5]);
  }
  const iso = sf.surfaceFields({ style: "isosurface", mode: "spectral_refractive", isosurfaces, defaults, lighting: shadowed });
  assert.equal(iso.style, "isosurface");
  assert.equal(iso.isosurfaces, undefined, "at the dataset's defaults the server's own apply");
  assert.equal(iso.lighting.shadows, true);
  // And through renderBody, next to the refractive mode's dispersion tolerance.
  const camera = { azimuth: 30, elevation: 20, distance: 2.5, target: [0, 0, 0] };
  const body = renderBody({ width: 8, height: 8, camera, mode: "spectral_refractive", step: 0.5, points, dispersion: 1, surfaces: iso });
  assert.equal(body.style, "isosurface");
  assert.equal(body.lighting.shadows, true);
  assert.equal(body.dispersion_tolerance, 1);
  // The volume style sends no isosurfaces, edited or not.
  assert.equal(sf.surfaceFields({ style: "volume", mode: "rgba", isosurfaces: moved, defaults, lighting }).isosurfaces, undefined);
});

test("renderBody merges the surface fields", () => {
  const camera = { azimuth: 30, elevation: 20, distance: 2.5, target: [0, 0, 0] };
  const surfaces = { style: "isosurface", isosurfaces: [{ value: 1 }], lighting: { shadows: true } };
  const body = renderBody({ width: 8, height: 8, camera, mode: "rgba", step: 0.5, points, surfaces });
  assert.equal(body.style, "isosurface");
  assert.deepEqual(body.isosurfaces, [{ value: 1 }]);
  assert.deepEqual(body.lighting, { shadows: true });
  const plain = renderBody({ width: 8, height: 8, camera, mode: "rgba", step: 0.5, points, surfaces: {} });
  for (const key of ["style", "isosurfaces", "lighting"]) assert.equal(key in plain, false, key);
});

test("the surface picker's labels", () => {
  const s = { value: 0.6000000238418579, rgb: [1, 1, 1], alpha: 1, material: "bone" };
  assert.equal(sf.isosurfaceLabel(s, 0, "spectral"), "1: 0.6 bone");
  assert.equal(sf.isosurfaceLabel(s, 1, "rgba"), "2: 0.6");
});
