// Unit tests of the transfer-function choices: `node --test client-web/test/` (run by scripts/test).
import { test } from "node:test";
import assert from "node:assert/strict";

import { choiceSpecs, keepChoice, ramp, tfChoices } from "../presets.js";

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

test("a preset loads its transfer function and library materials, a ramp spans the data's values", () => {
  const tfOf = (name) => ({ points: [{ value: name.length, rgb: [1, 1, 1], alpha: 0.5 }] });
  const answer = {
    presets: [
      { name: "ct-bone", suits: true, default: false, transfer_function: tfOf("ct-bone"), materials: { points: [{ value: 300, material: "bone" }] } },
      { name: "auto", suits: true, default: false, transfer_function: tfOf("auto") },
    ],
  };
  const meta = { value_range: [-32768, 32767], data_range: [-1024, 3071] };
  assert.deepEqual(choiceSpecs("preset:ct-bone", meta, answer), {
    transferFunction: tfOf("ct-bone"),
    materials: { points: [{ value: 300, material: "bone" }] },
  });
  assert.deepEqual(choiceSpecs("preset:auto", meta, answer), { transferFunction: tfOf("auto"), materials: null });
  assert.equal(choiceSpecs("preset:mri-brain", meta, answer), null, "a preset the answer lacks");
  const gray = choiceSpecs("gray", meta, answer);
  assert.deepEqual(
    gray.transferFunction.points.map((p) => p.value),
    [-1024 + 0.1 * 4095, 3071],
  );
  assert.equal(gray.materials, null);
  assert.equal(ramp("plaid", [0, 1]), null);
  // A missing range is [0, 1].
  assert.deepEqual(ramp("gray", undefined).points.map((p) => p.value), [0.1, 1]);
});

test("the dataset default is its transfer function and materials, else its default preset's, else the server's ramp", () => {
  const own = { points: [{ value: 1, rgb: [1, 0, 0], alpha: 1 }] };
  const mats = { points: [{ value: 1, material: "bone" }] };
  assert.deepEqual(choiceSpecs("", { default_transfer_function: own, default_materials: mats }, null), {
    transferFunction: own,
    materials: mats,
  });
  const skin = { points: [{ value: -400, rgb: [1, 1, 1], alpha: 0.2 }] };
  const answer = { presets: [{ name: "ct-skin", default: true, suits: true, transfer_function: skin }] };
  assert.deepEqual(choiceSpecs("", { value_range: [0, 1] }, answer), { transferFunction: skin, materials: null });
  assert.deepEqual(choiceSpecs("", { value_range: [0, 255] }, null).transferFunction.points, [
    { value: 0, rgb: [0, 0, 0], alpha: 0 },
    { value: 255, rgb: [1, 1, 1], alpha: 1 },
  ]);
});

test("a choice survives a dataset change only where the new dataset offers it", () => {
  const choices = tfChoices(ct);
  assert.equal(keepChoice("preset:ct-bone", choices), "preset:ct-bone");
  assert.equal(keepChoice("preset:mri-brain", choices), "");
  assert.equal(keepChoice("hot", choices), "hot");
});
