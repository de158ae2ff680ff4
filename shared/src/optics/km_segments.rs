//! Pre-integrated Kubelka-Munk segments: for a ray step of `step_mm` whose scalar value goes linearly from a front
//! value to a back value, the stack of that segment (reflectance seen from the front, from behind, and
//! transmittance) per band, at every pair of `entries` evenly spaced normalised values. A renderer reads one segment
//! per step with a bilinear look-up in (front, back), so a thin shell of material between two samples is integrated
//! instead of being hit or missed by a point sample (which is what draws rings on smooth volumes).
//!
//! **Construction.** Between entries `a < b` the segment crosses `b - a` entry intervals, each for a length
//! `step / (b - a)`; each crossing is a homogeneous sub-layer with the mixture at the interval's midpoint value, and
//! the sub-layers are composed front to back with the exact two-sided composition ([`km::Stack::then`]). A segment
//! whose value falls (`a > b`) is the rising one seen from behind ([`km::Stack::flipped`]); `a = b` is the
//! homogeneous layer of that value. For each span `b - a` all windows of consecutive sub-layers are composed by
//! the block prefix/suffix method (three compositions per entry), so a table costs `entries^2` layer evaluations
//! and `3 entries^2` compositions per band instead of `entries^3 / 6`: about 0.1 s for 256 entries and 31 bands on
//! one core. The table resolves material edges to one entry interval, like [`super::km_table::KmTable`].

use rayon::prelude::*;

use super::km::{self, KmComposition, Stack};
use super::km_table::{exactly_clear, locate, KmTableError};
use crate::material::map::MaterialMap;
use crate::windows::windows;

/// Entries per axis of the segment table (the front and back values); 256^2 x 31 bands (padded to 32) x 3 values
/// is 24 MiB.
pub const SEGMENT_ENTRIES: usize = 256;

/// The band planes of a segment table are padded to a multiple of this many bands: two SSE or one AVX register.
pub const BAND_LANES: usize = 8;

/// Largest table side accepted.
pub const MAX_SEGMENT_ENTRIES: usize = 1024;

/// Per (front, back) pair of entries and band: `[r_front, r_back, t]` of one pre-integrated step.
#[derive(Debug, Clone, PartialEq)]
pub struct KmSegmentTable {
    pub entries: usize,
    pub bands: usize,
    pub step_mm: f64,
    /// Bands per plane of [`Self::values`]: `bands` rounded up to a multiple of [`BAND_LANES`].
    pub stride: usize,
    /// `values[((back * entries + front) * 3 + {0: r_front, 1: r_back, 2: t}) * stride + band]`: per pair, one
    /// plane per quantity, so that a look-up runs over equal-length band slices (SIMD lanes). The planes are padded
    /// from `bands` to `stride` with a clear layer (R = 0, T = 1), so that a renderer may run whole SIMD registers
    /// over them: a clear padding band composes to a clear band.
    pub values: Vec<f32>,
    /// Per pair (`back * entries + front`): every band is exactly clear (R = 0 both ways, T = 1), so that a
    /// look-up between four such pairs is a clear segment, which leaves any stack exactly as it was.
    clear: Vec<bool>,
    /// Per cell of four pairs, by its lower pair (`back * entries + front`, both below `entries - 1`; false
    /// elsewhere): all four pairs are clear. One load per look-up in place of four.
    clear_cells: Vec<bool>,
}

impl KmSegmentTable {
    /// Builds the table of `map` for steps of `step_mm` (see the module documentation); `value_of_normalised` maps
    /// a normalised value to the map's data units, as for [`super::km_table::KmTable::build`].
    pub fn build(
        map: &MaterialMap,
        value_of_normalised: impl Fn(f64) -> f64 + Sync,
        entries: usize,
        step_mm: f64,
    ) -> Result<Self, KmTableError> {
        if !(2..=MAX_SEGMENT_ENTRIES).contains(&entries) {
            return Err(KmTableError::Entries(entries));
        }
        if !(step_mm.is_finite() && step_mm > 0.0) {
            return Err(KmTableError::Step(step_mm));
        }
        let bands = map.bands();
        let top = (entries - 1) as f64;
        // K and S per band at every entry and every interval midpoint (data values checked finite).
        let coefficients = |normalised: f64, entry: usize| -> Result<(Vec<f64>, Vec<f64>), KmTableError> {
            let value = value_of_normalised(normalised);
            if !value.is_finite() {
                return Err(KmTableError::Value {
                    entry,
                    normalised,
                    value,
                });
            }
            let (mut k, mut s, mut n) = (vec![0.0; bands], vec![0.0; bands], vec![0.0; bands]);
            map.eval_into_f64(value, &mut k, &mut s, &mut n)
                .unwrap_or_else(|_| unreachable!("buffers are sized from the map"));
            Ok((k, s))
        };
        let at_entries: Vec<_> = (0..entries)
            .map(|e| coefficients(e as f64 / top, e))
            .collect::<Result<_, _>>()?;
        let at_midpoints: Vec<_> = (0..entries - 1)
            .map(|e| coefficients((e as f64 + 0.5) / top, e))
            .collect::<Result<_, _>>()?;
        // One band at a time (in parallel): [r_front, r_back, t] for every (front, back).
        let per_band: Vec<Vec<[f32; 3]>> = (0..bands)
            .into_par_iter()
            .map(|band| {
                let k_mid: Vec<f64> = at_midpoints.iter().map(|(k, _)| k[band]).collect();
                let s_mid: Vec<f64> = at_midpoints.iter().map(|(_, s)| s[band]).collect();
                let mut out = vec![[0f32; 3]; entries * entries];
                for (e, (k, s)) in at_entries.iter().enumerate() {
                    let l = km::layer(k[band], s[band], step_mm);
                    out[e * entries + e] = [l.r as f32, l.r as f32, l.t as f32];
                }
                let mut sub = vec![Stack::<f64>::empty(); entries - 1];
                for span in 1..entries {
                    let h = step_mm / span as f64;
                    for (i, l) in sub.iter_mut().enumerate() {
                        *l = Stack::of(km::layer(k_mid[i], s_mid[i], h));
                    }
                    for (front, stack) in windows(&sub, span, |a, b| a.then(b, KmComposition::Exact))
                        .into_iter()
                        .enumerate()
                    {
                        let back = front + span;
                        let rising = [stack.r_front as f32, stack.r_back as f32, stack.t as f32];
                        out[back * entries + front] = rising;
                        out[front * entries + back] = [rising[1], rising[0], rising[2]];
                    }
                }
                out
            })
            .collect();
        let stride = bands.next_multiple_of(BAND_LANES);
        let mut values = vec![0f32; entries * entries * stride * 3];
        for pair in 0..entries * entries {
            values[(pair * 3 + 2) * stride..][..stride].fill(1.0);
        }
        for (band, table) in per_band.iter().enumerate() {
            for (pair, v) in table.iter().enumerate() {
                for (q, &x) in v.iter().enumerate() {
                    values[(pair * 3 + q) * stride + band] = x;
                }
            }
        }
        // The SIMD lanes' maxima rely on it (`spectral_lanes`: no NaN operand).
        debug_assert!(values.iter().all(|x| (0.0..=1.0).contains(x)));
        let clear = values
            .chunks_exact(3 * stride)
            .map(|pair| {
                let (r, t) = pair.split_at(2 * stride);
                exactly_clear(r, t)
            })
            .collect::<Vec<bool>>();
        let clear_cells = (0..entries * entries)
            .map(|pair| {
                let (back, front) = (pair / entries, pair % entries);
                back + 1 < entries
                    && front + 1 < entries
                    && [pair, pair + 1, pair + entries, pair + entries + 1]
                        .iter()
                        .all(|&p| clear[p])
            })
            .collect();
        Ok(Self {
            entries,
            bands,
            stride,
            step_mm,
            values,
            clear,
            clear_cells,
        })
    }

    /// The pre-integrated step between normalised values `front` and `back` (clamped to [0, 1]; NaN reads as 0),
    /// bilinear between entries, for every band: `[r_front, r_back, t]` into `out` (`bands` elements).
    #[inline]
    pub fn lookup(&self, front: f32, back: f32, out: &mut [[f32; 3]]) {
        let n = self.bands.min(out.len());
        let (mut rf, mut rb, mut t) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        self.lookup_into(front, back, &mut rf, &mut rb, &mut t);
        for (i, o) in out.iter_mut().take(n).enumerate() {
            *o = [rf[i], rb[i], t[i]];
        }
    }

    /// As [`Self::lookup`], into one slice per quantity (what the renderers' band arrays are); writes
    /// `min(bands, len)` values into each.
    #[inline(always)]
    pub fn lookup_into(&self, front: f32, back: f32, out_rf: &mut [f32], out_rb: &mut [f32], out_t: &mut [f32]) {
        let c = self.corners(front, back);
        let n = self.bands.min(out_rf.len()).min(out_rb.len()).min(out_t.len());
        for (q, out) in [out_rf, out_rb, out_t].into_iter().enumerate() {
            let [p00, p01, p10, p11] = c.plane(q, n);
            let out = &mut out[..n];
            for i in 0..out.len().min(p00.len()).min(p01.len()).min(p10.len()).min(p11.len()) {
                out[i] = SegmentCorners::lerp2(p00[i], p01[i], p10[i], p11[i], c.wf, c.wb);
            }
        }
    }

    /// The four entries around (`front`, `back`) and the weights between them, for a look-up that goes on with
    /// the values in the same pass over the bands (the KM renderer's fused segment layer).
    #[inline(always)]
    pub fn corners(&self, front: f32, back: f32) -> SegmentCorners<'_> {
        self.corners_at(locate(front, self.entries), locate(back, self.entries))
    }

    /// [`Self::corners`] of a look-up located already: the lower front and back entries (at most `entries - 2`)
    /// and the weights of the upper ones, as `locate` gives them (the SIMD lanes locate eight or sixteen rays'
    /// segments at once).
    #[inline(always)]
    pub fn corners_at(&self, (f0, wf): (usize, f32), (b0, wb): (usize, f32)) -> SegmentCorners<'_> {
        let n = self.entries;
        let stride = self.stride;
        let row = |b: usize, f: usize| &self.values[(b * n + f) * stride * 3..][..stride * 3];
        SegmentCorners {
            rows: [row(b0, f0), row(b0, f0 + 1), row(b0 + 1, f0), row(b0 + 1, f0 + 1)],
            stride,
            wf,
            wb,
            clear: self.clear_cells[b0 * n + f0],
        }
    }

    /// True when every pair of entries in `first..=last` is exactly clear in every band (empty-space skipping).
    pub fn is_transparent(&self, first: usize, last: usize) -> bool {
        let n = self.entries;
        let (first, last) = (first.min(n - 1), last.min(n - 1));
        (first..=last).all(|b| (first..=last).all(|f| self.clear[b * n + f]))
    }

    /// The table as f16 for the GPU: per (back, front) pair and lane group of four bands, two `vec4<u32>`: the first
    /// holds `(r_front, 1 - t)` per band (as `unpack2x16float` returns them), the second `(r_back, 0)` per band.
    /// 1 - t is stored rather than t for the reason given at [`super::km_table::KmTable::packed_f16_pairs`].
    pub fn packed_f16(&self) -> Vec<u32> {
        let groups = self.bands.div_ceil(4);
        let pairs = self.entries * self.entries;
        let mut out = vec![0u32; pairs * groups * 8];
        let h = |x: f32| half::f16::from_f32(x).to_bits() as u32;
        for pair in 0..pairs {
            for band in 0..self.bands {
                let v = |q: usize| self.values[(pair * 3 + q) * self.stride + band];
                let v = [v(0), v(1), v(2)];
                let base = (pair * groups + band / 4) * 8 + band % 4;
                out[base] = h(v[0]) | (h(1.0 - v[2]) << 16);
                out[base + 4] = h(v[1]);
            }
            // Padding lanes: R = 0, T = 1 (1 - T = 0), already zero.
        }
        out
    }
}

/// The four table rows around a (front, back) look-up, `[(b0, f0), (b0, f0 + 1), (b0 + 1, f0), (b0 + 1, f0 + 1)]`,
/// each `[r_front; stride] [r_back; stride] [t; stride]` ([`KmSegmentTable::values`], padded with clear bands),
/// with the weights of the upper front (`wf`) and back (`wb`) entries.
#[derive(Clone, Copy)]
pub struct SegmentCorners<'a> {
    pub rows: [&'a [f32]; 4],
    pub stride: usize,
    pub wf: f32,
    pub wb: f32,
    /// All four corners are exactly clear in every band, so the segment is too (the bilinear blend of equal
    /// corners is exactly their value): composing it changes no stack (the table's flags per pair).
    pub clear: bool,
}

impl<'a> SegmentCorners<'a> {
    /// Quantity `q` (0: r_front, 1: r_back, 2: t) of the four corners, bands `0..n` (`n <= stride`).
    #[inline(always)]
    pub fn plane(&self, q: usize, n: usize) -> [&'a [f32]; 4] {
        let plane = |row: &'a [f32]| &row[q * self.stride..][..n];
        let [c00, c01, c10, c11] = self.rows;
        [plane(c00), plane(c01), plane(c10), plane(c11)]
    }

    /// Bilinear between the corners, nested `a + (b - a) w` so that equal corners give exactly their value (a clear
    /// segment stays T = 1).
    #[inline(always)]
    pub fn lerp2(p00: f32, p01: f32, p10: f32, p11: f32, wf: f32, wb: f32) -> f32 {
        let lo = p00 + (p01 - p00) * wf;
        let hi = p10 + (p11 - p10) * wf;
        lo + (hi - lo) * wb
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::material::by_name;
    use crate::material::map::MaterialMap;
    use crate::spectrum::WavelengthGrid;

    fn grid() -> WavelengthGrid {
        WavelengthGrid::visible(8).unwrap()
    }

    fn map() -> MaterialMap {
        let (water, red, blue) = (
            by_name("water").unwrap(),
            by_name("cc-red").unwrap(),
            by_name("cc-blue").unwrap(),
        );
        MaterialMap::from_materials(&grid(), &[(0.0, &water), (0.3, &water), (0.32, &red), (1.0, &blue)]).unwrap()
    }

    #[test]
    fn windows_equal_direct_composition() {
        let seq: Vec<_> = (0..11)
            .map(|i| Stack::of(km::layer(0.1 * i as f64, 1.0 + (i % 3) as f64, 0.3)))
            .collect();
        for span in 1..=11 {
            let w = windows(&seq, span, |a, b| a.then(b, KmComposition::Exact));
            assert_eq!(w.len(), 12 - span);
            for (i, got) in w.iter().enumerate() {
                let want = seq[i..i + span]
                    .iter()
                    .fold(Stack::empty(), |acc, &l| acc.then(l, KmComposition::Exact));
                for (a, b) in [(got.r_front, want.r_front), (got.r_back, want.r_back), (got.t, want.t)] {
                    assert!((a - b).abs() < 1e-13, "span {span} at {i}: {got:?} vs {want:?}");
                }
            }
        }
    }

    #[test]
    fn entries_equal_sublayers_composed_directly() {
        let m = map();
        let n = 33;
        let step = 0.7;
        let t = KmSegmentTable::build(&m, |v| v, n, step).unwrap();
        let band = 5;
        let (mut k, mut s, mut ior) = (vec![0.0; 8], vec![0.0; 8], vec![0.0; 8]);
        for (front, back) in [(0, 0), (3, 20), (20, 3), (9, 10), (0, 32), (32, 0), (17, 17)] {
            let span = (back as i64 - front as i64).unsigned_abs() as usize;
            let lo = front.min(back);
            let want = if span == 0 {
                m.eval_into_f64(front as f64 / 32.0, &mut k, &mut s, &mut ior).unwrap();
                Stack::of(km::layer(k[band], s[band], step))
            } else {
                let rising = (lo..lo + span).fold(Stack::empty(), |acc, i| {
                    m.eval_into_f64((i as f64 + 0.5) / 32.0, &mut k, &mut s, &mut ior)
                        .unwrap();
                    acc.then(
                        Stack::of(km::layer(k[band], s[band], step / span as f64)),
                        KmComposition::Exact,
                    )
                });
                if back > front {
                    rising
                } else {
                    rising.flipped()
                }
            };
            let mut out = vec![[0f32; 3]; 8];
            t.lookup(front as f32 / 32.0, back as f32 / 32.0, &mut out);
            let got = out[band];
            for (a, b) in [(got[0], want.r_front), (got[1], want.r_back), (got[2], want.t)] {
                assert!((a as f64 - b).abs() < 1e-6, "({front}, {back}): {got:?} vs {want:?}");
            }
        }
    }

    #[test]
    fn a_constant_segment_is_the_layer_and_clear_ranges_are_transparent() {
        let m = map();
        let t = KmSegmentTable::build(&m, |v| v, 64, 0.5).unwrap();
        // Entries 0..=18 lie in the clear water plateau (v <= 0.3): water absorbs a little, so not transparent.
        assert!(!t.is_transparent(0, 5));
        let (air, blue) = (by_name("air").unwrap(), by_name("cc-blue").unwrap());
        let air = MaterialMap::from_materials(&grid(), &[(0.0, &air), (0.5, &air), (1.0, &blue)]).unwrap();
        let t = KmSegmentTable::build(&air, |v| v, 64, 0.5).unwrap();
        assert!(t.is_transparent(0, 31));
        assert!(!t.is_transparent(0, 33));
        let mut out = vec![[0f32; 3]; 8];
        t.lookup(0.1, 0.4, &mut out);
        assert!(out.iter().all(|v| *v == [0.0, 0.0, 1.0]));
    }

    #[test]
    fn lookups_are_finite_for_any_input() {
        let t = KmSegmentTable::build(&map(), |v| v, 16, 0.5).unwrap();
        let mut out = vec![[0f32; 3]; 8];
        for (f, b) in [
            (f32::NAN, 0.5),
            (-1.0, 2.0),
            (f32::INFINITY, f32::NEG_INFINITY),
            (1.0, 1.0),
        ] {
            t.lookup(f, b, &mut out);
            assert!(out.iter().flatten().all(|v| v.is_finite() && (0.0..=1.0).contains(v)));
        }
        assert!(KmSegmentTable::build(&map(), |v| v, 1, 0.5).is_err());
        assert!(KmSegmentTable::build(&map(), |v| v, 16, 0.0).is_err());
        assert!(KmSegmentTable::build(&map(), |_| f64::NAN, 16, 0.5).is_err());
    }

    #[test]
    fn planes_are_padded_with_a_clear_layer_and_the_gpu_packing_reads_the_bands() {
        let t = KmSegmentTable::build(&map(), |v| v, 12, 0.5).unwrap();
        // 8 bands need no padding; 9..=16 pad to 16.
        assert_eq!((t.bands, t.stride), (8, 8));
        let grid9 = WavelengthGrid::visible(9).unwrap();
        let red = by_name("cc-red").unwrap();
        let m9 = MaterialMap::from_materials(&grid9, &[(0.0, &red), (1.0, &red)]).unwrap();
        let t9 = KmSegmentTable::build(&m9, |v| v, 12, 0.5).unwrap();
        assert_eq!((t9.bands, t9.stride), (9, 16));
        for pair in 0..12 * 12 {
            for q in 0..3 {
                let pad = &t9.values[(pair * 3 + q) * 16 + 9..][..7];
                assert!(
                    pad.iter().all(|&v| v == if q == 2 { 1.0 } else { 0.0 }),
                    "pair {pair}, plane {q}"
                );
            }
        }
        // The GPU's f16 words hold, per pair and band, what a look-up at the entries returns.
        let packed = t9.packed_f16();
        let groups = 9usize.div_ceil(4);
        let mut out = vec![[0f32; 3]; 9];
        for (back, front) in [(0usize, 0usize), (3, 7), (11, 2), (11, 11)] {
            t9.lookup(front as f32 / 11.0, back as f32 / 11.0, &mut out);
            let pair = back * 12 + front;
            for (band, want) in out.iter().enumerate() {
                let base = (pair * groups + band / 4) * 8 + band % 4;
                let h = |w: u32| half::f16::from_bits(w as u16).to_f32();
                let got = [h(packed[base]), h(packed[base + 4]), 1.0 - h(packed[base] >> 16)];
                for (g, w) in got.iter().zip(want) {
                    assert!(
                        (g - w).abs() < 2e-3,
                        "({front}, {back}) band {band}: {got:?} vs {want:?}"
                    );
                }
            }
        }
    }
}
