// Transfer-function choices of the panel, without DOM: the dataset's default, the presets that suit the dataset
// (GET /api/v1/presets?dataset=ID) and two ramps over the data's values; and what a choice loads into the editor.

/// The ramps the panel always offers, over the values present in the dataset.
export const RAMPS = [
  ["gray", "gray ramp"],
  ["hot", "hot"],
];

/// Options `[{ value, label }]` for the transfer-function select: "dataset default" (naming the preset it is made
/// from, where there is one), each preset that suits the dataset, then the ramps. `presets` is the answer of
/// `GET /api/v1/presets?dataset=ID`, or null when it could not be loaded.
export function tfChoices(presets) {
  const list = Array.isArray(presets?.presets) ? presets.presets : [];
  const fallback = list.find((p) => p.default);
  const out = [{ value: "", label: fallback ? `dataset default (${fallback.name})` : "dataset default" }];
  for (const p of list) {
    if (p.suits && !p.default) out.push({ value: `preset:${p.name}`, label: `preset: ${p.name}` });
  }
  for (const [value, label] of RAMPS) out.push({ value, label });
  return out;
}

/// The transfer function and material map a choice loads into the editor, as `{ transferFunction, materials }` in
/// the API's shapes (`materials` null where the choice has none), or null for a preset the answer lacks. `meta` is
/// the dataset's `GET /api/v1/datasets/{id}`, `presets` the answer of `GET /api/v1/presets?dataset=ID`.
/// - "": the dataset's defaults: its default transfer function (else its default preset's, else the grey ramp the
///   server falls back to) and its default materials;
/// - "preset:NAME": the preset resolved for the dataset, with its library materials where it has them;
/// - a ramp: over the values present in the data (`data_range`), materials derived from it.
export function choiceSpecs(choice, meta, presets) {
  const list = Array.isArray(presets?.presets) ? presets.presets : [];
  if (typeof choice === "string" && choice.startsWith("preset:")) {
    const p = list.find((q) => q.name === choice.slice("preset:".length));
    if (!p?.transfer_function) return null;
    return { transferFunction: p.transfer_function, materials: p.materials ?? null };
  }
  const range = Array.isArray(meta?.data_range) ? meta.data_range : meta?.value_range;
  const r = ramp(choice, range);
  if (r) return { transferFunction: r, materials: null };
  const fallback = list.find((q) => q.default)?.transfer_function;
  const [lo, hi] = Array.isArray(meta?.value_range) ? meta.value_range : [0, 1];
  const serverRamp = {
    points: [
      { value: lo, rgb: [0, 0, 0], alpha: 0 },
      { value: hi, rgb: [1, 1, 1], alpha: 1 },
    ],
  };
  return {
    transferFunction: meta?.default_transfer_function ?? fallback ?? serverRamp,
    materials: meta?.default_materials ?? null,
  };
}

/// A ramp's transfer function over `[lo, hi]`, or null for an unknown name.
export function ramp(name, valueRange) {
  const [lo, hi] = Array.isArray(valueRange) && valueRange.length === 2 ? valueRange : [0, 1];
  const at = (t) => lo + t * (hi - lo);
  switch (name) {
    case "gray":
      return { points: [{ value: at(0.1), rgb: [0, 0, 0], alpha: 0 }, { value: at(1), rgb: [1, 1, 1], alpha: 0.6 }] };
    case "hot":
      return {
        points: [
          { value: at(0.1), rgb: [0, 0, 0], alpha: 0 },
          { value: at(0.4), rgb: [0.9, 0.1, 0.0], alpha: 0.3 },
          { value: at(1), rgb: [1, 0.9, 0.3], alpha: 0.9 },
        ],
      };
    default:
      return null;
  }
}

/// Keeps the current choice when the new dataset offers it too, else the dataset's default.
export function keepChoice(current, choices) {
  return choices.some((c) => c.value === current) ? current : "";
}
