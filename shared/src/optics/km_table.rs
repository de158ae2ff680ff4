//! Precomputed Kubelka-Munk tables (Strengert et al., Sec. 4): for a fixed ray step `step_mm`, the reflectance and
//! transmittance of one step through the mixture at each of `entries` evenly spaced normalised scalar values, per
//! band. A raycaster then reads a layer per sample with one filtered texture fetch instead of evaluating eq. (2).
//!
//! Entry `i` holds the layer at the normalised value `v = i / (entries - 1)`; [`KmTable::lookup`] interpolates
//! linearly between entries. A GPU reproduces this with linear filtering at texture coordinate
//! `(v (entries - 1) + 0.5) / entries` (texel centres), although hardware filtering quantises the weight (8 bits on
//! common GPUs), which adds up to about |R1 - R0| / 512 between neighbouring entries.
//!
//! Tables are computed in f64 with [`km::layer`] of the exact mixture and stored as f32 (and optionally as f16
//! pairs, [`KmTable::packed_f16_pairs`], with a rounding error of at most 2.4e-4 for values in [0, 1]).
//!
//! **Resolution.** Interpolating R and T between entries is not the same as evaluating the layer of the
//! interpolated mixture: R and T are nonlinear in K and S, and the map itself has kinks at its points. Where the map
//! changes slowly the error is negligible; at a sharp material edge it is large unless many entries fall inside the
//! edge. Measured by the test `resolution_error_at_a_sharp_edge`: 31 bands, step 0.5 mm, a map going from clear water
//! (0 to 0.45) to the ColorChecker red pigment (0.46; K up to 10.4 /mm, so the optical depth (K + S) d of one step
//! jumps by up to 5.7 within 1 % of the range), then on to the blue pigment (1.0); 120 000 random values, half of them in
//! [0.44, 0.47]; absolute error in R or T of `lookup` (f32) against `km::layer` (f64) of the exact mixture:
//!
//! | entries | max error | mean error | max error where v > 0.5 (smooth part) |
//! |--------:|----------:|-----------:|--------------------------------------:|
//! |      64 |    3.5e-1 |     3.5e-2 |                                1.5e-3 |
//! |     256 |    3.2e-1 |     1.1e-2 |                                9.1e-5 |
//! |    1024 |    1.1e-1 |     8.9e-4 |                                5.8e-6 |
//! |    4096 |    2.6e-2 |     6.5e-5 |                                5.0e-7 |
//! |    1601 (map points on entries) | 1.3e-2 | 1.9e-4 |                    2.4e-6 |
//!
//! While an entry interval is wider than the edge (64, 256) the edge is smeared over it and the error is O(1). Past
//! that, the kinks at the map's points give an error falling as 1/entries and the curvature one as 1/entries^2
//! (which is all that is left in the smooth part). Placing the map's points exactly on entries removes the kink
//! error (1601 aligned entries beat 4096 unaligned ones). Rule of thumb: the error stays below ~1e-2 when the
//! optical depth `(K + S) step` changes by less than ~0.05 between neighbouring entries. Renderers that need exact
//! layers at arbitrary step lengths (refracted paths, adaptive steps) use a [`KsTable`] of the mixed K and S
//! instead, which interpolates exactly within a segment of the map, and evaluate [`km::layer`] per sample.

use super::km;
use super::km_segments::BAND_LANES;
use crate::material::map::MaterialMap;

/// Largest table size accepted: 65536 entries is far past the point where resolution stops mattering (see the module
/// documentation) and keeps a 64-band table at 32 MiB.
pub const MAX_ENTRIES: usize = 1 << 16;

/// Errors building a table. The field names are those of [`KmTable::build`] / [`KsTable::build`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KmTableError {
    #[error("entries: {0} is outside 2..={MAX_ENTRIES}")]
    Entries(usize),
    #[error("step_mm: {0} must be finite and positive")]
    Step(f64),
    #[error("value_of_normalised: entry {entry} (v = {normalised}) maps to {value}, which is not finite")]
    Value { entry: usize, normalised: f64, value: f64 },
}

fn check_entries(entries: usize) -> Result<(), KmTableError> {
    if (2..=MAX_ENTRIES).contains(&entries) {
        Ok(())
    } else {
        Err(KmTableError::Entries(entries))
    }
}

/// The data value of each entry, checked to be finite.
fn entry_values(
    entries: usize,
    value_of_normalised: impl Fn(f64) -> f64,
) -> Result<impl Iterator<Item = f64>, KmTableError> {
    let values: Vec<f64> = (0..entries)
        .map(|entry| {
            let normalised = entry as f64 / (entries - 1) as f64;
            let value = value_of_normalised(normalised);
            if value.is_finite() {
                Ok(value)
            } else {
                Err(KmTableError::Value {
                    entry,
                    normalised,
                    value,
                })
            }
        })
        .collect::<Result<_, _>>()?;
    Ok(values.into_iter())
}

/// The lower entry (at most `entries - 2`) and the weight of the upper one for a normalised value in a table of
/// `entries` entries; NaN reads as 0, the ends clamp. Both KM tables locate with it (the SIMD lanes mirror it).
#[inline]
pub fn locate(v: f32, entries: usize) -> (usize, f32) {
    let last = entries - 1;
    let pos = if v > 0.0 { v.min(1.0) * last as f32 } else { 0.0 };
    // pos >= 0, so truncation is the floor (without a libm call).
    let i = (pos as usize).min(last - 1);
    (i, (pos - i as f32).clamp(0.0, 1.0))
}

/// Interpolates rows `i` and `i + 1` of a `[entry * stride + band]` table into `out` (at most `stride` values).
#[inline(always)]
fn lerp_rows(table: &[f32], stride: usize, i: usize, w: f32, out: &mut [f32]) {
    let n = out.len().min(stride);
    lerp_pair((&table[i * stride..][..n], &table[(i + 1) * stride..][..n]), w, out);
}

/// `a + (b - a) w` band by band into `out` (at most as many values as the rows hold).
#[inline(always)]
fn lerp_pair((a, b): RowPair<'_>, w: f32, out: &mut [f32]) {
    // Slices of one length, so that the loop runs in SIMD lanes without bounds checks.
    let n = out.len().min(a.len()).min(b.len());
    let (a, b, out) = (&a[..n], &b[..n], &mut out[..n]);
    for k in 0..n {
        out[k] = a[k] + (b[k] - a[k]) * w;
    }
}

/// Two consecutive entries' values of one quantity, band by band: the rows a look-up interpolates.
pub type RowPair<'a> = (&'a [f32], &'a [f32]);

/// Bands of reflectance `r` and transmittance `t` that are exactly a clear layer (R = 0, T = 1 in every band): one
/// that leaves any stack as it was (the tables' clear flags).
pub(crate) fn exactly_clear(r: &[f32], t: &[f32]) -> bool {
    r.iter().all(|&v| v == 0.0) && t.iter().all(|&v| v == 1.0)
}

/// Per-entry, per-band reflectance and transmittance of one ray step (see the module documentation).
#[derive(Debug, Clone, PartialEq)]
pub struct KmTable {
    pub entries: usize,
    pub bands: usize,
    /// The step length (mm) the layers were computed for.
    pub step_mm: f64,
    /// Bands per entry in [`Self::r`] and [`Self::t`]: `bands` rounded up to a multiple of
    /// [`super::km_segments::BAND_LANES`]. The padding bands are a clear layer (R = 0, T = 1), so that a renderer
    /// may run whole SIMD registers over an entry: a clear band composes to a clear band.
    pub stride: usize,
    /// `r[entry * stride + band]`.
    pub r: Vec<f32>,
    /// `t[entry * stride + band]`.
    pub t: Vec<f32>,
    /// Per entry: every band is exactly clear (R = 0, T = 1), so that a look-up between two such entries is a
    /// clear layer, which leaves any stack exactly as it was.
    clear: Vec<bool>,
}

impl KmTable {
    /// Builds the table of `map` for steps of `step_mm` mm. `value_of_normalised` maps a normalised texture value
    /// in [0, 1] to the map's data units (e.g. `|v| lo + v * (hi - lo)` for a volume normalised from [lo, hi]).
    pub fn build(
        map: &MaterialMap,
        value_of_normalised: impl Fn(f64) -> f64,
        entries: usize,
        step_mm: f64,
    ) -> Result<Self, KmTableError> {
        check_entries(entries)?;
        if !(step_mm.is_finite() && step_mm > 0.0) {
            return Err(KmTableError::Step(step_mm));
        }
        let bands = map.bands();
        let stride = bands.next_multiple_of(BAND_LANES);
        let (mut k, mut s, mut ior) = (vec![0.0; bands], vec![0.0; bands], vec![0.0; bands]);
        let mut r = Vec::with_capacity(entries * stride);
        let mut t = Vec::with_capacity(entries * stride);
        for value in entry_values(entries, value_of_normalised)? {
            map.eval_into_f64(value, &mut k, &mut s, &mut ior)
                .unwrap_or_else(|_| unreachable!("buffers are sized from the map"));
            for (&kb, &sb) in k.iter().zip(&s) {
                let l = km::layer(kb, sb, step_mm);
                r.push(l.r as f32);
                t.push(l.t as f32);
            }
            r.resize(r.len() + stride - bands, 0.0);
            t.resize(t.len() + stride - bands, 1.0);
        }
        // The SIMD lanes' maxima rely on it (`spectral_lanes`: no NaN operand).
        debug_assert!(r.iter().chain(&t).all(|x| (0.0..=1.0).contains(x)));
        let clear = r
            .chunks_exact(stride)
            .zip(t.chunks_exact(stride))
            .map(|(r, t)| exactly_clear(r, t))
            .collect();
        Ok(Self {
            entries,
            bands,
            stride,
            step_mm,
            r,
            t,
            clear,
        })
    }

    /// R and T of one step at the normalised value `v` (clamped to [0, 1]; NaN reads as 0), interpolated linearly
    /// between entries. Writes `min(bands, out.len())` values into each output; the rest is left untouched.
    #[inline]
    pub fn lookup(&self, v_normalised: f32, out_r: &mut [f32], out_t: &mut [f32]) {
        let (r, t, w, _) = self.rows(v_normalised, self.bands);
        lerp_pair(r, w, out_r);
        lerp_pair(t, w, out_t);
    }

    /// The two table rows [`Self::lookup`] interpolates for value `v_normalised`, R's and T's, cut to the first
    /// `bands` bands (at most [`Self::stride`]: the padding bands are clear), the weight of the second, and whether
    /// both rows are exactly clear in every band (so is the layer between them: the blend of equal rows is exactly
    /// their value): for callers that fuse the look-up into their own band loop.
    #[inline(always)]
    pub fn rows(&self, v_normalised: f32, bands: usize) -> (RowPair<'_>, RowPair<'_>, f32, bool) {
        self.rows_at(locate(v_normalised, self.entries), bands)
    }

    /// [`Self::rows`] of a value located already ([`locate`]: the lower entry, at most `entries - 2`, and the
    /// upper one's weight).
    #[inline(always)]
    pub fn rows_at(&self, (i, w): (usize, f32), bands: usize) -> (RowPair<'_>, RowPair<'_>, f32, bool) {
        let n = bands.min(self.stride);
        let (a, b) = (i * self.stride, (i + 1) * self.stride);
        (
            (&self.r[a..a + n], &self.r[b..b + n]),
            (&self.t[a..a + n], &self.t[b..b + n]),
            w,
            self.clear[i] && self.clear[i + 1],
        )
    }

    /// As [`Self::lookup`] for the bands `bands` only, written to the same positions of the outputs (a single
    /// wavelength's path after dispersion splits a ray needs one band, not all).
    #[inline(always)]
    pub fn lookup_bands(&self, v_normalised: f32, bands: std::ops::Range<usize>, out_r: &mut [f32], out_t: &mut [f32]) {
        let (i, w) = locate(v_normalised, self.entries);
        let (lo, hi) = (bands.start.min(self.bands), bands.end.min(self.bands));
        let (a, b) = (i * self.stride, (i + 1) * self.stride);
        for band in lo..hi {
            out_r[band] = self.r[a + band] + (self.r[b + band] - self.r[a + band]) * w;
            out_t[band] = self.t[a + band] + (self.t[b + band] - self.t[a + band]) * w;
        }
    }

    /// True when every entry in `first..=last` is exactly clear (R = 0, T = 1 in every band): samples whose
    /// value falls there contribute nothing, so empty-space skipping may jump over them.
    pub fn is_transparent(&self, first: usize, last: usize) -> bool {
        let rows = first.min(self.entries)..(last + 1).min(self.entries);
        self.clear[rows].iter().all(|&clear| clear)
    }

    /// u32 words per entry in [`Self::packed_f16_pairs`]: one per band, rounded up to a multiple of 4 so that each
    /// entry starts on a `vec4<u32>` boundary (a 31-band table has 32 words, 8 `vec4<u32>`, per entry).
    pub fn words_per_entry(&self) -> usize {
        self.bands.div_ceil(4) * 4
    }

    /// The table as f16 pairs for the GPU: word `entry * words_per_entry() + band` holds R as f16 in its low 16 bits
    /// and 1 - T as f16 in its high 16 bits, which is what WGSL `unpack2x16float(word)` returns as `vec2(R, 1 - T)`.
    /// Storing 1 - T rather than T keeps nearly clear layers exact: f16 spacing just below 1 is 4.9e-4, so a T of
    /// 0.9999 would round to 1 and hundreds of steps would lose their attenuation, while 1e-4 is stored to 0.1%.
    /// Padding words are 0.
    pub fn packed_f16_pairs(&self) -> Vec<u32> {
        let wpe = self.words_per_entry();
        let mut out = vec![0u32; self.entries * wpe];
        for entry in 0..self.entries {
            for band in 0..self.bands {
                let idx = entry * self.stride + band;
                let r = half::f16::from_f32(self.r[idx]).to_bits() as u32;
                let a = half::f16::from_f32(1.0 - self.t[idx]).to_bits() as u32;
                out[entry * wpe + band] = r | (a << 16);
            }
        }
        out
    }
}

/// Per-entry, per-band mixed K and S (1/mm) and index of refraction, for renderers that evaluate [`km::layer`] per
/// sample at arbitrary step lengths (refracted paths). Same indexing and interpolation as [`KmTable`]; interpolating
/// K, S and n is exact between entries that lie within one segment of the map, since the mixture is linear there.
#[derive(Debug, Clone, PartialEq)]
pub struct KsTable {
    pub entries: usize,
    pub bands: usize,
    /// `k[entry * bands + band]`, 1/mm.
    pub k: Vec<f32>,
    /// `s[entry * bands + band]`, 1/mm.
    pub s: Vec<f32>,
    /// `ior[entry * bands + band]`.
    pub ior: Vec<f32>,
}

impl KsTable {
    /// Samples `map` at `entries` normalised values (see [`KmTable::build`] for `value_of_normalised`).
    pub fn build(
        map: &MaterialMap,
        value_of_normalised: impl Fn(f64) -> f64,
        entries: usize,
    ) -> Result<Self, KmTableError> {
        check_entries(entries)?;
        let bands = map.bands();
        let (mut k, mut s, mut ior) = (
            vec![0f32; entries * bands],
            vec![0f32; entries * bands],
            vec![0f32; entries * bands],
        );
        for (entry, value) in entry_values(entries, value_of_normalised)?.enumerate() {
            let row = entry * bands..(entry + 1) * bands;
            map.eval_into(value, &mut k[row.clone()], &mut s[row.clone()], &mut ior[row])
                .unwrap_or_else(|_| unreachable!("rows are sized from the map"));
        }
        Ok(Self {
            entries,
            bands,
            k,
            s,
            ior,
        })
    }

    /// The index of refraction alone at `v` (what a refracting march needs per sample).
    pub fn lookup_ior(&self, v_normalised: f32, out_ior: &mut [f32]) {
        let (i, w) = locate(v_normalised, self.entries);
        lerp_rows(&self.ior, self.bands, i, w, out_ior);
    }

    /// As [`Self::lookup_ior`] for the bands `bands` only, written to the same positions of `out_ior`.
    #[inline]
    pub fn lookup_ior_bands(&self, v_normalised: f32, bands: std::ops::Range<usize>, out_ior: &mut [f32]) {
        let (i, w) = locate(v_normalised, self.entries);
        let (lo, hi) = (bands.start.min(self.bands), bands.end.min(self.bands));
        let (a, b) = (&self.ior[i * self.bands..], &self.ior[(i + 1) * self.bands..]);
        for band in lo..hi {
            out_ior[band] = a[band] + (b[band] - a[band]) * w;
        }
    }

    /// K and S (1/mm) at `v` for the bands `bands` only, written to the same positions of the outputs (a partial
    /// segment's layer is evaluated from them at its true length).
    #[inline(always)]
    pub fn lookup_ks_bands(
        &self,
        v_normalised: f32,
        bands: std::ops::Range<usize>,
        out_k: &mut [f32],
        out_s: &mut [f32],
    ) {
        let (i, w) = locate(v_normalised, self.entries);
        let (lo, hi) = (bands.start.min(self.bands), bands.end.min(self.bands));
        let (a, b) = (i * self.bands, (i + 1) * self.bands);
        for band in lo..hi {
            out_k[band] = self.k[a + band] + (self.k[b + band] - self.k[a + band]) * w;
            out_s[band] = self.s[a + band] + (self.s[b + band] - self.s[a + band]) * w;
        }
    }

    /// True when K and S are exactly 0 in every band at every entry in `first..=last` (clear media).
    pub fn is_clear(&self, first: usize, last: usize) -> bool {
        let rows = first.min(self.entries)..(last + 1).min(self.entries);
        let span = rows.start * self.bands..rows.end * self.bands;
        self.k[span.clone()].iter().all(|&k| k == 0.0) && self.s[span].iter().all(|&s| s == 0.0)
    }

    /// True when the index differs between bands at some entry (dispersion).
    pub fn is_dispersive(&self) -> bool {
        self.ior
            .chunks(self.bands.max(1))
            .any(|e| e.iter().any(|&n| (n - e[0]).abs() > 1e-6))
    }

    /// True when every entry in `first..=last` has the index of air (1) in every band.
    pub fn is_air_index(&self, first: usize, last: usize) -> bool {
        let rows = first.min(self.entries)..(last + 1).min(self.entries);
        self.ior[rows.start * self.bands..rows.end * self.bands]
            .iter()
            .all(|&n| (n - 1.0).abs() <= 1e-6)
    }

    /// K, S and n at the normalised value `v` (clamped to [0, 1]; NaN reads as 0), interpolated linearly between
    /// entries. Writes `min(bands, out.len())` values into each output.
    pub fn lookup(&self, v_normalised: f32, out_k: &mut [f32], out_s: &mut [f32], out_ior: &mut [f32]) {
        let (i, w) = locate(v_normalised, self.entries);
        lerp_rows(&self.k, self.bands, i, w, out_k);
        lerp_rows(&self.s, self.bands, i, w, out_s);
        lerp_rows(&self.ior, self.bands, i, w, out_ior);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::material::by_name;
    use crate::spectrum::WavelengthGrid;
    use crate::test_rng::XorShift;

    fn edge_map() -> MaterialMap {
        let grid = WavelengthGrid::paper();
        let water = by_name("water").unwrap();
        let red = by_name("cc-red").unwrap();
        let blue = by_name("cc-blue").unwrap();
        MaterialMap::from_materials(&grid, &[(0.0, &water), (0.45, &water), (0.46, &red), (1.0, &blue)]).unwrap()
    }

    #[test]
    fn rejects_bad_parameters() {
        let map = edge_map();
        assert_eq!(KmTable::build(&map, |v| v, 1, 1.0), Err(KmTableError::Entries(1)));
        assert_eq!(
            KmTable::build(&map, |v| v, MAX_ENTRIES + 1, 1.0),
            Err(KmTableError::Entries(MAX_ENTRIES + 1))
        );
        assert_eq!(KmTable::build(&map, |v| v, 16, 0.0), Err(KmTableError::Step(0.0)));
        assert!(matches!(
            KmTable::build(&map, |v| v, 16, f64::NAN),
            Err(KmTableError::Step(_))
        ));
        assert!(matches!(
            KmTable::build(&map, |v| if v > 0.5 { f64::NAN } else { v }, 16, 1.0),
            Err(KmTableError::Value { entry: 8, .. })
        ));
        assert!(matches!(KsTable::build(&map, |v| v, 0), Err(KmTableError::Entries(0))));
    }

    #[test]
    fn entries_hold_exact_layers_and_lookup_interpolates() {
        let map = edge_map();
        let table = KmTable::build(&map, |v| v, 101, 0.5).unwrap();
        // 31 bands padded to 32 with a clear layer.
        assert_eq!(table.stride, 32);
        assert_eq!((table.r.len(), table.t.len()), (101 * 32, 101 * 32));
        for e in 0..101 {
            assert_eq!(
                (table.r[e * 32 + 31], table.t[e * 32 + 31]),
                (0.0, 1.0),
                "padding of entry {e}"
            );
        }
        let (mut r, mut t) = (vec![0f32; 31], vec![0f32; 31]);
        for i in [0usize, 46, 73, 100] {
            let v = i as f64 / 100.0;
            table.lookup(v as f32, &mut r, &mut t);
            let m = map.eval(v);
            for b in 0..31 {
                let l = km::layer(m.k.values()[b], m.s.values()[b], 0.5);
                assert!(
                    (r[b] as f64 - l.r).abs() < 1e-6 && (t[b] as f64 - l.t).abs() < 1e-6,
                    "{i} {b}"
                );
            }
        }
        // Halfway between two entries: the mean of both.
        table.lookup(0.705, &mut r, &mut t);
        let mid = 0.5 * (table.r[70 * 32 + 3] + table.r[71 * 32 + 3]);
        assert!((r[3] - mid).abs() < 1e-6);
        // Out of range and NaN clamp to the ends.
        let (mut r0, mut t0) = (vec![0f32; 31], vec![0f32; 31]);
        table.lookup(-3.0, &mut r, &mut t);
        table.lookup(f32::NAN, &mut r0, &mut t0);
        assert_eq!((&r[..], &t[..]), (&table.r[..31], &table.t[..31]));
        assert_eq!((r0, t0), (r.clone(), t.clone()));
        table.lookup(7.0, &mut r, &mut t);
        assert_eq!(&r[..], &table.r[100 * 32..100 * 32 + 31]);
        // Short outputs get the first bands only.
        let (mut r3, mut t3) = ([0f32; 3], [0f32; 3]);
        table.lookup(1.0, &mut r3, &mut t3);
        assert_eq!(&r3[..], &table.r[100 * 32..100 * 32 + 3]);
    }

    #[test]
    fn f16_pairs_are_laid_out_for_unpack2x16float() {
        let map = edge_map();
        let table = KmTable::build(&map, |v| v, 64, 0.5).unwrap();
        let wpe = table.words_per_entry();
        assert_eq!(wpe, 32);
        let packed = table.packed_f16_pairs();
        assert_eq!(packed.len(), 64 * wpe);
        let mut max_err = 0f32;
        for e in 0..64 {
            for b in 0..31 {
                let w = packed[e * wpe + b];
                let r = half::f16::from_bits((w & 0xffff) as u16).to_f32();
                let t = 1.0 - half::f16::from_bits((w >> 16) as u16).to_f32();
                max_err = max_err
                    .max((r - table.r[e * 32 + b]).abs())
                    .max((t - table.t[e * 32 + b]).abs());
                // Nearly clear layers keep their attenuation to 0.1%.
                let absorbed = 1.0 - table.t[e * 32 + b];
                if absorbed > 1e-6 {
                    assert!(
                        ((1.0 - t) - absorbed).abs() <= 1e-3 * absorbed + 1e-7,
                        "{t} vs {}",
                        table.t[e * 32 + b]
                    );
                }
            }
            assert_eq!(packed[e * wpe + 31], 0, "padding");
        }
        assert!(max_err <= 2.45e-4, "{max_err}");
        // R = 1.0 in the low half and 1 - T = 0.5 in the high half, as unpack2x16float reads them.
        let one = KmTable {
            entries: 2,
            bands: 1,
            stride: 1,
            step_mm: 1.0,
            r: vec![1.0, 1.0],
            t: vec![0.5, 0.5],
            clear: vec![false, false],
        };
        assert_eq!(one.words_per_entry(), 4);
        assert_eq!(one.packed_f16_pairs(), vec![0x3800_3c00, 0, 0, 0, 0x3800_3c00, 0, 0, 0]);
    }

    #[test]
    fn ks_table_gives_exact_layers_at_any_step() {
        let map = edge_map();
        let ks = KsTable::build(&map, |v| v, 256).unwrap();
        let (mut k, mut s, mut n) = (vec![0f32; 31], vec![0f32; 31], vec![0f32; 31]);
        // Inside one segment of the map the mixture is linear, so interpolation is exact.
        let v = 0.8123;
        ks.lookup(v as f32, &mut k, &mut s, &mut n);
        let m = map.eval(v);
        for b in 0..31 {
            assert!((k[b] as f64 - m.k.values()[b]).abs() < 1e-5 * (1.0 + m.k.values()[b]));
            assert!((s[b] as f64 - m.s.values()[b]).abs() < 1e-6);
            for step in [0.1, 0.77, 3.0] {
                let a = km::layer(k[b], s[b], step as f32);
                let e = km::layer(m.k.values()[b], m.s.values()[b], step);
                assert!((a.r as f64 - e.r).abs() < 1e-5 && (a.t as f64 - e.t).abs() < 1e-5);
            }
        }
        assert!(
            (n[0] - 1.0).abs() < 1e-6,
            "water -> pigment mixture index at 0.8: {}",
            n[0]
        );
    }

    #[test]
    fn resolution_error_at_a_sharp_edge() {
        let map = edge_map();
        let step = 0.5;
        let mut rng = XorShift(0x2545_f491_4f6c_dd1d);
        // Half uniform over [0, 1], half in and around the edge [0.44, 0.47].
        let values: Vec<f64> = (0..120_000)
            .map(|i| {
                let u = rng.next_f64();
                if i % 2 == 0 {
                    u
                } else {
                    0.44 + 0.03 * u
                }
            })
            .collect();
        let exact: Vec<Vec<km::Layer<f64>>> = values
            .iter()
            .map(|&v| {
                let m = map.eval(v);
                (0..31)
                    .map(|b| km::layer(m.k.values()[b], m.s.values()[b], step))
                    .collect()
            })
            .collect();
        let measure = |entries: usize| {
            let table = KmTable::build(&map, |v| v, entries, step).unwrap();
            let (mut r, mut t) = (vec![0f32; 31], vec![0f32; 31]);
            let (mut max_err, mut sum_err, mut count, mut smooth_max) = (0f64, 0f64, 0usize, 0f64);
            for (&v, ex) in values.iter().zip(&exact) {
                table.lookup(v as f32, &mut r, &mut t);
                for b in 0..31 {
                    let e = (r[b] as f64 - ex[b].r).abs().max((t[b] as f64 - ex[b].t).abs());
                    max_err = max_err.max(e);
                    sum_err += e;
                    count += 1;
                    if v > 0.5 {
                        smooth_max = smooth_max.max(e);
                    }
                }
            }
            let mean = sum_err / count as f64;
            println!("entries {entries:5}: max {max_err:.2e}  mean {mean:.2e}  smooth part max {smooth_max:.2e}");
            (entries, max_err, mean, smooth_max)
        };
        let results: Vec<_> = [64usize, 256, 1024, 4096].into_iter().map(measure).collect();
        for w in results.windows(2) {
            assert!(w[1].1 < w[0].1 && w[1].2 < w[0].2, "{results:?}");
        }
        // The measured values of the module documentation, with 50 % headroom.
        let bounds = [(3.5e-1, 3.5e-2), (3.2e-1, 1.1e-2), (1.1e-1, 8.9e-4), (2.6e-2, 6.5e-5)];
        for (&(entries, max_err, mean, smooth), (bmax, bmean)) in results.iter().zip(bounds) {
            assert!(
                max_err < 1.5 * bmax && mean < 1.5 * bmean,
                "{entries}: {max_err:e} {mean:e}"
            );
            if entries >= 256 {
                assert!(smooth < 1e-4, "{entries}: smooth part {smooth:e}");
            }
        }
        // With the map's points (0.45, 0.46) on entries (entries - 1 a multiple of 100) the kinks are sampled
        // exactly and only the curvature error remains: 1601 aligned entries beat 4096 unaligned ones.
        let aligned = measure(1601);
        assert!(aligned.1 < 0.75 * results[3].1, "{aligned:?} vs {:?}", results[3]);
    }
}
