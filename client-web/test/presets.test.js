// Unit tests of the transfer-function choices: `node --test client-web/test/` (run by scripts/test).
import { test } from "node:test";
import assert from "node:assert/strict";

import { keepChoice, ramp, tfChoices, tfParams } from "../presets.js";

const ct = {
  dataset: "ds-1",
  data_kind: "ct",
  presets: [
    { name: "auto", suits: true, default: false },
    { name: "ct-skin", suits: true, default: true },
    { name: "ct-bone", suits: true, default: false },
    { name: "mri-brain", suits: false, default: false },
  ],
};

test("a CT offers its default, the presets that suit it and the ramps", () => {
  const values = tfChoices(ct).map((c) => c.value);
  assert.deepEqual(values, ["", "preset:auto", "preset:ct-bone", "gray", "hot"]);
  assert.equal(tfChoices(ct)[0].label, "dataset default (ct-skin)");
});

test("without presets (not loaded, or a built-in with its own default) the default and the ramps remain", () => {
  for (const answer of [null, undefined, {}, { presets: "nope" }]) {
    assert.deepEqual(
      tfChoices(answer).map((c) => c.value),
      ["", "gray", "hot"],
    );
  }
  assert.equal(tfChoices({ presets: [{ name: "auto", suits: true, default: false }] })[0].label, "dataset default");
});

test("a preset is sent by name, a ramp as a transfer function over the value range, the default as nothing", () => {
  assert.deepEqual(tfParams("preset:ct-bone", [-1024, 3071]), { preset: "ct-bone" });
  assert.deepEqual(tfParams("", [0, 255]), {});
  assert.deepEqual(tfParams("preset:", [0, 255]), {});
  const gray = JSON.parse(tfParams("gray", [0, 100]).transfer_function);
  assert.deepEqual(gray.points.map((p) => p.value), [10, 100]);
  assert.equal(ramp("plaid", [0, 1]), null);
  // A missing range is [0, 1].
  assert.deepEqual(ramp("gray", undefined).points.map((p) => p.value), [0.1, 1]);
});

test("a choice survives a dataset change only where the new dataset offers it", () => {
  const choices = tfChoices(ct);
  assert.equal(keepChoice("preset:ct-bone", choices), "preset:ct-bone");
  assert.equal(keepChoice("preset:mri-brain", choices), "");
  assert.equal(keepChoice("hot", choices), "hot");
});
