// Transfer-function choices of the panel, without DOM: the dataset's default, the presets that suit the dataset
// (GET /api/v1/presets?dataset=ID) and two ramps over the value range; and the render parameters of a choice.

/// The ramps the panel always offers, over the dataset's value range.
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

/// The query parameters a choice adds to a render request: `{ preset }` for a preset, `{ transfer_function }` (as
/// JSON) for a ramp, nothing for the dataset's default. `valueRange` is the dataset's `value_range`.
export function tfParams(choice, valueRange) {
  if (typeof choice === "string" && choice.startsWith("preset:")) {
    const name = choice.slice("preset:".length);
    return name ? { preset: name } : {};
  }
  const tf = ramp(choice, valueRange);
  return tf ? { transfer_function: JSON.stringify(tf) } : {};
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
