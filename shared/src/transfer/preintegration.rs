//! Pre-integrated classification (Engel, Kraus, Ertl 2001).
//!
//! Entry `(front, back)` holds the premultiplied (associated) colour and opacity of a ray segment of length `step`
//! (units of the smallest voxel spacing, like the transfer function's opacities) along which the normalised scalar
//! goes linearly from `s_front = front / (size - 1)` to `s_back = back / (size - 1)`:
//!
//! ```text
//! s(x)     = s_front + (s_back - s_front) x / step
//! alpha    = 1 - exp(-integral_0^step tau(s(x)) dx)
//! colour   = integral_0^step c(s(x)) tau(s(x)) exp(-integral_0^x tau(s(x')) dx') dx
//! ```
//!
//! with `tau = -ln(1 - alpha_tf)` the transfer function's extinction and `c` its colour.
//!
//! **Index order:** `rgba[back * size + front]`: as a `size x size` 2D texture, x (the fast axis) is the front
//! value and y the back value. A shader samples it at `((s_front * (size-1) + 0.5) / size,
//! (s_back * (size-1) + 0.5) / size)` ([`PreIntegrationTable::texture_coord`]).
//!
//! **Numerics:** tau and c are tabulated at `samples_per_cell` points per table cell of the normalised axis (mapped to
//! data units by the caller's closure); each segment is split into one sub-interval per fine cell it crosses, tau and
//! c are taken constant over a sub-interval (mean of its end samples) and attenuated exactly within it. The scheme is
//! second order in the fine spacing and exact for constant segments, so `front == back` reproduces
//! [`super::correct_opacity`].

use rayon::prelude::*;

use super::{alpha_to_extinction, RgbaTransferFunction, TransferError};
use crate::windows::windows;

pub const DEFAULT_TABLE_SIZE: usize = 256;
/// Fine samples per table cell used by [`PreIntegrationTable::build`].
pub const DEFAULT_SAMPLES_PER_CELL: usize = 4;
/// Largest accepted table size (the GPU's 2D texture limit is at least 8192; 4096^2 entries are 256 MiB).
pub const MAX_TABLE_SIZE: usize = 4096;
pub const MAX_SAMPLES_PER_CELL: usize = 256;

/// A pre-integration table; see the module docs for the layout.
#[derive(Debug, Clone, PartialEq)]
pub struct PreIntegrationTable {
    pub size: usize,
    /// Segment length in units of the smallest voxel spacing.
    pub step: f64,
    /// Premultiplied `[r, g, b, alpha]` (linear sRGB), indexed `[back * size + front]`.
    pub rgba: Vec<[f32; 4]>,
}

impl PreIntegrationTable {
    /// Builds the table with [`DEFAULT_SAMPLES_PER_CELL`]. `to_data_units` maps a normalised scalar in [0, 1] to the
    /// transfer function's data units (e.g. `|s| volume.to_data_units(s)`).
    pub fn build(
        tf: &RgbaTransferFunction,
        to_data_units: impl Fn(f64) -> f64 + Sync,
        size: usize,
        step: f64,
    ) -> Result<Self, TransferError> {
        Self::build_with_resolution(tf, to_data_units, size, step, DEFAULT_SAMPLES_PER_CELL)
    }

    /// As [`Self::build`] with an explicit integration resolution.
    pub fn build_with_resolution(
        tf: &RgbaTransferFunction,
        to_data_units: impl Fn(f64) -> f64 + Sync,
        size: usize,
        step: f64,
        samples_per_cell: usize,
    ) -> Result<Self, TransferError> {
        if !(2..=MAX_TABLE_SIZE).contains(&size) {
            return Err(TransferError::TableSize { got: size });
        }
        if !(step.is_finite() && step > 0.0) {
            return Err(TransferError::Step(step));
        }
        if !(1..=MAX_SAMPLES_PER_CELL).contains(&samples_per_cell) {
            return Err(TransferError::SamplesPerCell { got: samples_per_cell });
        }
        let cells = (size - 1) * samples_per_cell;
        // Fine samples of (tau, r, g, b) at normalised values m / cells.
        let fine: Vec<[f64; 4]> = (0..=cells)
            .into_par_iter()
            .map(|m| {
                let (c, a) = tf.eval(to_data_units(m as f64 / cells as f64));
                [alpha_to_extinction(a), c.r, c.g, c.b]
            })
            .collect();
        // Sub-interval k lies between fine samples k and k + 1; its mean colour is the same in every segment.
        let colour: Vec<[f64; 3]> = fine
            .windows(2)
            .map(|w| [1, 2, 3].map(|ch| 0.5 * (w[0][ch] + w[1][ch])))
            .collect();
        let mut rgba = vec![[0.0f32; 4]; size * size];
        for k in 0..size {
            let m = k * samples_per_cell;
            rgba[k * size + k] = constant_segment(fine[m], step);
        }
        // Segments `d` entries long (|back - front| = d) cut their sub-intervals to the same length, so they are
        // windows of d x samples_per_cell consecutive equal sub-layers composed by `over`: every window of one
        // length costs O(n) (`crate::windows`), and each sub-layer's exponential is taken once per length rather
        // than once per segment (the 256-entry table: 0.26 M exponentials and O(n^2) compositions, not 22 M of each).
        let diagonals: Vec<Vec<(usize, [f32; 4])>> = (1..size)
            .into_par_iter()
            .map(|d| {
                let span = d * samples_per_cell;
                let h = step / span as f64;
                let rising: Vec<Over> = fine
                    .windows(2)
                    .zip(&colour)
                    .map(|(w, c)| Over::layer(-(-(0.5 * (w[0][0] + w[1][0])) * h).exp_m1(), *c))
                    .collect();
                // The same sub-layers met from the other end: windows composed back to front.
                let up = windows(&rising, span, Over::then);
                let down = windows(&rising, span, |front, behind| behind.then(front));
                let mut out = Vec::with_capacity(2 * (size - d));
                for lo in 0..size - d {
                    let (hi, first) = (lo + d, lo * samples_per_cell);
                    // Entries are [back * size + front].
                    out.push((hi * size + lo, up[first].entry()));
                    out.push((lo * size + hi, down[first].entry()));
                }
                out
            })
            .collect();
        for (index, entry) in diagonals.into_iter().flatten() {
            rgba[index] = entry;
        }
        Ok(Self { size, step, rgba })
    }

    pub fn index(&self, front: usize, back: usize) -> usize {
        back * self.size + front
    }

    /// Entry for table indices `(front, back)`, clamped to the table.
    pub fn get(&self, front: usize, back: usize) -> [f32; 4] {
        let last = self.size - 1;
        self.rgba[self.index(front.min(last), back.min(last))]
    }

    /// Bilinear look-up for a segment from normalised value `front` to `back` (both clamped to [0, 1]; NaN reads as
    /// 0). This is the filtering the GPU shader does by hand with `textureLoad`.
    #[inline(always)]
    pub fn lookup(&self, front: f32, back: f32) -> [f32; 4] {
        let top = (self.size - 1) as f32;
        let locate = |v: f32| {
            // `max` first: NaN reads as 0 (`clamp` would keep it).
            #[allow(clippy::manual_clamp)]
            let x = v.max(0.0).min(1.0) * top;
            // SAFETY: 0 <= x <= size - 1 < 2^31 (MAX_TABLE_SIZE), so the truncation (the floor, without a libm
            // call) is in range.
            let i = (unsafe { x.to_int_unchecked::<u32>() } as usize).min(self.size - 2);
            (i, x - i as f32)
        };
        let ((f0, wf), (b0, wb)) = (locate(front), locate(back));
        // Lane-wise the same operations as per channel, four at a time.
        let at = |f: usize, b: usize| glam::Vec4::from_array(self.rgba[b * self.size + f]);
        let (a00, a10, a01, a11) = (at(f0, b0), at(f0 + 1, b0), at(f0, b0 + 1), at(f0 + 1, b0 + 1));
        let lo = a00 + (a10 - a00) * wf;
        let hi = a01 + (a11 - a01) * wf;
        (lo + (hi - lo) * wb).to_array()
    }

    /// True when segments whose two values both lie in the entry range `first..=last` are exactly transparent:
    /// the entry (first, last) integrates the transfer function over the whole range, so it is zero only if
    /// the extinction is zero everywhere in it, and with it every entry inside the range.
    pub fn is_transparent(&self, first: usize, last: usize) -> bool {
        let clear = |e: [f32; 4]| e.iter().all(|&c| c == 0.0);
        clear(self.get(first, last)) && clear(self.get(last, first))
    }

    /// Texture coordinate of normalised scalar `s` along either table axis (texel centres at the sample points).
    pub fn texture_coord(&self, s: f64) -> f64 {
        (s * (self.size - 1) as f64 + 0.5) / self.size as f64
    }
}

/// Associated colour and transmittance of a stack of sub-layers, composed front to back.
#[derive(Clone, Copy, Debug)]
struct Over {
    colour: [f64; 3],
    transmittance: f64,
}

impl Over {
    /// A sub-layer of opacity `alpha` and colour `c`.
    fn layer(alpha: f64, c: [f64; 3]) -> Self {
        Over {
            colour: c.map(|c| alpha * c),
            transmittance: 1.0 - alpha,
        }
    }

    /// `self` in front of `behind`.
    fn then(self, behind: Over) -> Over {
        Over {
            colour: [0, 1, 2].map(|ch| self.colour[ch] + self.transmittance * behind.colour[ch]),
            transmittance: self.transmittance * behind.transmittance,
        }
    }

    /// The table entry: premultiplied colour (never above the opacity, which rounding could otherwise give) and
    /// opacity.
    fn entry(self) -> [f32; 4] {
        finish(self.colour, 1.0 - self.transmittance)
    }
}

fn finish(c: [f64; 3], alpha: f64) -> [f32; 4] {
    let a = alpha.clamp(0.0, 1.0);
    [c[0].min(a) as f32, c[1].min(a) as f32, c[2].min(a) as f32, a as f32]
}

/// A segment of constant scalar: the exact single-sample result.
fn constant_segment([tau, r, g, b]: [f64; 4], step: f64) -> [f32; 4] {
    let alpha = -(-tau * step).exp_m1();
    finish([r * alpha, g * alpha, b * alpha], alpha)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::color::Rgb;
    use crate::transfer::{correct_opacity, TransferPoint};

    fn pt(value: f64, rgb: [f64; 3], alpha: f64) -> TransferPoint {
        TransferPoint {
            value,
            rgb: Rgb::from_array(rgb),
            alpha,
        }
    }

    /// A CT-like TF in Hounsfield units with a sharp peak and an opaque end.
    fn ct_tf() -> RgbaTransferFunction {
        RgbaTransferFunction::new(vec![
            pt(-1000.0, [0.0, 0.0, 0.0], 0.0),
            pt(-200.0, [0.0, 0.0, 0.0], 0.0),
            pt(0.0, [0.9, 0.4, 0.3], 0.3),
            pt(50.0, [1.0, 0.2, 0.1], 0.05),
            pt(400.0, [1.0, 1.0, 0.9], 0.9),
            pt(1200.0, [1.0, 1.0, 1.0], 1.0),
        ])
        .unwrap()
    }

    fn hu(s: f64) -> f64 {
        -1000.0 + s * 3000.0
    }

    /// Each segment integrated on its own, sub-interval by sub-interval (the table's former build, O(n^3)): the
    /// table must hold these numbers.
    fn segment_alone(fine: &[[f64; 4]], from: usize, to: usize, step: f64) -> [f32; 4] {
        let n = from.abs_diff(to);
        if n == 0 {
            let [tau, r, g, b] = fine[from];
            let alpha = -(-tau * step).exp_m1();
            return [r * alpha, g * alpha, b * alpha, alpha].map(|x| x.min(alpha.clamp(0.0, 1.0)) as f32);
        }
        let h = step / n as f64;
        let (mut transmittance, mut colour) = (1.0f64, [0.0f64; 3]);
        for q in 0..n {
            let (m0, m1) = if to > from {
                (from + q, from + q + 1)
            } else {
                (from - q, from - q - 1)
            };
            let (a, b) = (fine[m0], fine[m1]);
            let seg_alpha = -(-(0.5 * (a[0] + b[0])) * h).exp_m1();
            let w = transmittance * seg_alpha;
            for ch in 0..3 {
                colour[ch] += w * 0.5 * (a[ch + 1] + b[ch + 1]);
            }
            transmittance *= 1.0 - seg_alpha;
        }
        let alpha = (1.0 - transmittance).clamp(0.0, 1.0);
        [
            colour[0].min(alpha) as f32,
            colour[1].min(alpha) as f32,
            colour[2].min(alpha) as f32,
            alpha as f32,
        ]
    }

    #[test]
    fn the_table_is_every_segment_integrated_on_its_own() {
        let tf = ct_tf();
        for (size, spc, step) in [(17, 3, 0.5), (32, 4, 1.0), (9, 1, 2.5)] {
            let t = PreIntegrationTable::build_with_resolution(&tf, hu, size, step, spc).unwrap();
            let cells = (size - 1) * spc;
            let fine: Vec<[f64; 4]> = (0..=cells)
                .map(|m| {
                    let (c, a) = tf.eval(hu(m as f64 / cells as f64));
                    [alpha_to_extinction(a), c.r, c.g, c.b]
                })
                .collect();
            for back in 0..size {
                for front in 0..size {
                    let alone = segment_alone(&fine, front * spc, back * spc, step);
                    let got = t.get(front, back);
                    // The same sums in another association: equal up to f64 rounding, so to f32 within an ulp.
                    for (a, b) in got.iter().zip(alone) {
                        assert!(
                            (a - b).abs() <= 1e-6 * b.abs().max(1e-3),
                            "size {size}, ({front}, {back}): {got:?} vs {alone:?}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn diagonal_is_single_sample_opacity_corrected() {
        let tf = ct_tf();
        for step in [0.25, 1.0, 2.5] {
            let t = PreIntegrationTable::build(&tf, hu, 64, step).unwrap();
            for i in 0..64 {
                let (c, a) = tf.eval(hu(i as f64 / 63.0));
                let alpha = correct_opacity(a, step);
                let e = t.get(i, i);
                assert!((f64::from(e[3]) - alpha).abs() < 1e-6, "{i}: {e:?} vs {alpha}");
                assert!((f64::from(e[0]) - c.r * alpha).abs() < 1e-6);
                assert!((f64::from(e[2]) - c.b * alpha).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn constant_tf_has_constant_extinction() {
        let tf = RgbaTransferFunction::new(vec![pt(0.0, [0.2, 0.4, 0.6], 0.35)]).unwrap();
        let t = PreIntegrationTable::build(&tf, |s| s, 32, 1.7).unwrap();
        let alpha = correct_opacity(0.35, 1.7);
        for e in &t.rgba {
            assert!((f64::from(e[3]) - alpha).abs() < 1e-6);
            assert!((f64::from(e[1]) - 0.4 * alpha).abs() < 1e-6);
        }
    }

    #[test]
    fn converges_with_finer_integration() {
        let tf = ct_tf();
        let reference = PreIntegrationTable::build_with_resolution(&tf, hu, 32, 1.0, 128).unwrap();
        let err = |spc: usize| {
            let t = PreIntegrationTable::build_with_resolution(&tf, hu, 32, 1.0, spc).unwrap();
            t.rgba
                .iter()
                .zip(&reference.rgba)
                .flat_map(|(a, b)| (0..4).map(move |c| (a[c] - b[c]).abs()))
                .fold(0.0f32, f32::max)
        };
        let (e1, e4, e16) = (err(1), err(4), err(16));
        eprintln!("max abs error vs 128 samples/cell: 1 -> {e1}, 4 -> {e4}, 16 -> {e16}");
        assert!(e4 < 0.5 * e1 && e16 < 0.5 * e4, "{e1} {e4} {e16}");
        assert!(e16 < 1e-3, "{e16}");
    }

    #[test]
    fn symmetric_cases() {
        let tf = ct_tf();
        let t = PreIntegrationTable::build(&tf, hu, 48, 1.0).unwrap();
        for f in (0..48).step_by(5) {
            for b in (0..48).step_by(3) {
                // Total extinction does not depend on the direction of traversal.
                assert!((t.get(f, b)[3] - t.get(b, f)[3]).abs() < 1e-6);
            }
        }
        // With a constant colour, colour = c * alpha in both directions.
        let grey = RgbaTransferFunction::new(vec![pt(0.0, [0.5; 3], 0.0), pt(1.0, [0.5; 3], 0.9)]).unwrap();
        let t = PreIntegrationTable::build(&grey, |s| s, 16, 1.0).unwrap();
        for f in 0..16 {
            for b in 0..16 {
                let e = t.get(f, b);
                assert!((e[0] - 0.5 * e[3]).abs() < 1e-6);
                assert!((e[3] - t.get(b, f)[3]).abs() < 1e-6);
            }
        }
        // Front-weighted colour: entering a red region first shows more red than leaving it last.
        let two =
            RgbaTransferFunction::new(vec![pt(0.0, [1.0, 0.0, 0.0], 0.9), pt(1.0, [0.0, 0.0, 1.0], 0.9)]).unwrap();
        let t = PreIntegrationTable::build(&two, |s| s, 16, 3.0).unwrap();
        let (rb, br) = (t.get(0, 15), t.get(15, 0));
        assert!(rb[0] > rb[2] && br[2] > br[0]);
        assert!((rb[0] - br[2]).abs() < 1e-6);
    }

    #[test]
    fn bounded_and_indexed() {
        let tf = ct_tf();
        let t = PreIntegrationTable::build(&tf, hu, 40, 4.0).unwrap();
        assert_eq!(t.rgba.len(), 1600);
        for e in &t.rgba {
            assert!(e.iter().all(|v| v.is_finite() && *v >= 0.0));
            assert!(e[3] <= 1.0);
            assert!(e[0] <= e[3] && e[1] <= e[3] && e[2] <= e[3]);
        }
        // Row = back, column = front: the first row goes from varying fronts into the transparent value 0.
        assert_eq!(t.index(3, 1), 43);
        assert_eq!(t.get(0, 0), [0.0; 4]);
        assert!((t.texture_coord(0.0) - 0.5 / 40.0).abs() < 1e-12);
        assert!((t.texture_coord(1.0) - 39.5 / 40.0).abs() < 1e-12);
    }

    #[test]
    fn rejects_bad_parameters() {
        let tf = ct_tf();
        assert_eq!(
            PreIntegrationTable::build(&tf, hu, 1, 1.0),
            Err(TransferError::TableSize { got: 1 })
        );
        assert!(matches!(
            PreIntegrationTable::build(&tf, hu, 16, 0.0),
            Err(TransferError::Step(_))
        ));
        assert!(matches!(
            PreIntegrationTable::build(&tf, hu, 16, f64::NAN),
            Err(TransferError::Step(_))
        ));
        assert!(PreIntegrationTable::build_with_resolution(&tf, hu, 16, 1.0, 0).is_err());
        // A closure returning NaN must not poison the table.
        let t = PreIntegrationTable::build(&tf, |_| f64::NAN, 8, 1.0).unwrap();
        assert!(t.rgba.iter().flatten().all(|v| v.is_finite()));
    }

    #[test]
    fn default_table_has_every_entry_in_range() {
        // Its build time is in docs/benchmarks.md ("Transfer-function changes"), not here.
        let t = PreIntegrationTable::build(&ct_tf(), hu, DEFAULT_TABLE_SIZE, 1.0).unwrap();
        assert_eq!(t.rgba.len(), DEFAULT_TABLE_SIZE * DEFAULT_TABLE_SIZE);
        assert!(t.rgba.iter().flatten().all(|c| (0.0..=1.0).contains(c)));
    }
}
