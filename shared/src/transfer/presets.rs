//! Transfer-function and material presets for datasets that come without them (uploads, data-directory files),
//! chosen from the data.
//!
//! - [`Preset::Auto`] (any data): the histogram's dominant value and the peak around it (the background: air,
//!   the zero outside an MRI's head, padding) are transparent; the rest, from the background's edge to the top of
//!   the data, ramps from faint red-brown to a denser ivory, so the common tissue is translucent over the volume's
//!   depth and the densest percent is nearly opaque within a tenth of it.
//! - CT presets in Hounsfield units ([`DataKind::Ct`]): `ct-skin` (a translucent skin shell over soft tissue, with
//!   bone showing through), `ct-bone` (bone only), `ct-vessels` (contrast-filled vessels, 150-450 HU, red, over
//!   faint bone). Each has a material map of library materials: `soft-tissue`, `bone` and `haemoglobin` (blood).
//! - `mri-brain` ([`DataKind::Mri`]): from the histogram like `auto`, with the darkest fifth of the tissue (CSF)
//!   clear, grey and white matter pink to cream, and the brightest percent (scalp fat on T1) faint again, so it
//!   does not hide the brain.
//!
//! Alphas are per unit step (the smallest voxel spacing), as everywhere in [`crate::transfer`].

use super::{RgbaTransferFunction, TransferError, TransferPoint};
use crate::color::Rgb;

/// Errors building a histogram.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PresetError {
    #[error("histogram: needs at least one bin")]
    NoBins,
    #[error("histogram: range [{lo}, {hi}] must be finite and ordered")]
    Range { lo: f64, hi: f64 },
    #[error(transparent)]
    Transfer(#[from] TransferError),
}

/// Voxel counts in equal bins over `[lo, hi]` (data units).
#[derive(Debug, Clone, PartialEq)]
pub struct Histogram {
    counts: Vec<u64>,
    lo: f64,
    hi: f64,
}

impl Histogram {
    pub fn new(counts: Vec<u64>, lo: f64, hi: f64) -> Result<Self, PresetError> {
        if counts.is_empty() {
            return Err(PresetError::NoBins);
        }
        if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
            return Err(PresetError::Range { lo, hi });
        }
        Ok(Self { counts, lo, hi })
    }

    pub fn counts(&self) -> &[u64] {
        &self.counts
    }

    pub fn range(&self) -> (f64, f64) {
        (self.lo, self.hi)
    }

    /// The data value at position `pos` in bins (0 is `lo`, `counts.len()` is `hi`).
    pub fn value_at(&self, pos: f64) -> f64 {
        self.lo + (self.hi - self.lo) * pos / self.counts.len() as f64
    }

    fn total(&self, bins: std::ops::Range<usize>) -> u64 {
        self.counts[bins].iter().sum()
    }

    /// The background: the dominant bin and the peak around it, as the half-open bin range it covers. The peak
    /// extends while counts stay above 2 % of the dominant one and until a valley below 30 % of it; a second peak
    /// of at least half the first within the next quarter of the range (air behind CT padding) is taken in too.
    pub fn background(&self) -> std::ops::Range<usize> {
        let n = self.counts.len();
        let c = &self.counts;
        let mut m = 0;
        for (i, &v) in c.iter().enumerate() {
            if v > c[m] {
                m = i;
            }
        }
        let peak = c[m] as f64;
        let within = |i: usize, from: usize| {
            let v = c[i] as f64;
            let prev = c[from] as f64;
            v > 0.02 * peak && !(v > prev && prev < 0.3 * peak)
        };
        let mut hi = m + 1;
        let mut rounds = 0;
        loop {
            while hi < n && within(hi, hi - 1) {
                hi += 1;
            }
            let reach = (hi + n / 4).min(n);
            match (hi..reach).find(|&j| c[j] as f64 >= 0.5 * peak) {
                Some(j) if rounds < 3 => {
                    hi = j + 1;
                    rounds += 1;
                }
                _ => break,
            }
        }
        let mut lo = m;
        while lo > 0 && within(lo - 1, lo) {
            lo -= 1;
        }
        lo..hi
    }

    /// The value below which a fraction `p` of the voxels in `bins` lie (linear within a bin).
    fn percentile(&self, bins: std::ops::Range<usize>, p: f64) -> f64 {
        let total = self.total(bins.clone()) as f64;
        if total <= 0.0 {
            return self.value_at(bins.start as f64);
        }
        let target = p.clamp(0.0, 1.0) * total;
        let mut acc = 0.0;
        for i in bins.clone() {
            let v = self.counts[i] as f64;
            if acc + v >= target && v > 0.0 {
                return self.value_at(i as f64 + (target - acc) / v);
            }
            acc += v;
        }
        self.value_at(bins.end as f64)
    }
}

/// What kind of data a dataset holds, as far as its metadata tells.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DataKind {
    /// CT in Hounsfield units.
    Ct,
    /// A medical scan that is not CT (read from NIfTI, NRRD or DICOM without HU): MRI, as far as presets go.
    Mri,
    /// Anything else (raw data, phantoms).
    Other,
}

impl DataKind {
    /// `units` HU (any case), or no units and values spanning air (-1000 HU, or padding down to -3100) to at
    /// least soft tissue, as a NIfTI CT with `scl_slope`/`scl_inter` has: [`DataKind::Ct`]. Else a dataset read
    /// from a medical file format: [`DataKind::Mri`]. Else [`DataKind::Other`].
    pub fn detect(units: Option<&str>, data_range: (f64, f64), medical_file: bool) -> DataKind {
        let (min, max) = data_range;
        let hu_units = units.is_some_and(|u| u.trim().eq_ignore_ascii_case("hu"));
        let hu_like = units.is_none() && medical_file && (-3100.0..=-900.0).contains(&min) && max >= 0.0;
        if hu_units || hu_like {
            DataKind::Ct
        } else if medical_file {
            DataKind::Mri
        } else {
            DataKind::Other
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            DataKind::Ct => "ct",
            DataKind::Mri => "mri",
            DataKind::Other => "other",
        }
    }
}

/// What a preset needs to know about a dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct DataSummary {
    /// Over the values present (the data range).
    pub histogram: Histogram,
    pub kind: DataKind,
    /// The volume's largest side in unit steps (smallest voxel spacings): how deep a ray goes.
    pub depth_steps: f64,
}

/// The presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Preset {
    Auto,
    CtSkin,
    CtBone,
    CtVessels,
    MriBrain,
}

const CLEAR: [f64; 3] = [0.0; 3];
const SKIN: [f64; 3] = [0.9, 0.62, 0.52];
const TISSUE: [f64; 3] = [0.8, 0.42, 0.38];
const BONE: [f64; 3] = [1.0, 0.95, 0.85];
const BLOOD: [f64; 3] = [0.8, 0.08, 0.06];

impl Preset {
    pub const ALL: [Preset; 5] = [
        Preset::Auto,
        Preset::CtSkin,
        Preset::CtBone,
        Preset::CtVessels,
        Preset::MriBrain,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Preset::Auto => "auto",
            Preset::CtSkin => "ct-skin",
            Preset::CtBone => "ct-bone",
            Preset::CtVessels => "ct-vessels",
            Preset::MriBrain => "mri-brain",
        }
    }

    pub fn from_name(name: &str) -> Option<Preset> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }

    pub fn description(self) -> &'static str {
        match self {
            Preset::Auto => "From the histogram: the dominant background clear, the rest from translucent to dense",
            Preset::CtSkin => "CT (HU): a translucent skin shell and soft tissue, bone showing through",
            Preset::CtBone => "CT (HU): bone only (from 150 HU), ivory",
            Preset::CtVessels => "CT with contrast (HU): vessels at 150-450 HU in red, bone faint",
            Preset::MriBrain => "MRI: background and CSF clear, grey and white matter pink to cream, scalp fat faint",
        }
    }

    /// The kind of data the preset is made for; `None` for any.
    pub fn kind(self) -> Option<DataKind> {
        match self {
            Preset::Auto => None,
            Preset::CtSkin | Preset::CtBone | Preset::CtVessels => Some(DataKind::Ct),
            Preset::MriBrain => Some(DataKind::Mri),
        }
    }

    pub fn suits(self, kind: DataKind) -> bool {
        self.kind().is_none_or(|k| k == kind)
    }

    /// The preset a dataset of `kind` gets by default.
    pub fn default_for(kind: DataKind) -> Preset {
        match kind {
            DataKind::Ct => Preset::CtSkin,
            DataKind::Mri => Preset::MriBrain,
            DataKind::Other => Preset::Auto,
        }
    }

    /// The preset's transfer function for the dataset `data` (data units).
    pub fn transfer_function(self, data: &DataSummary) -> Result<RgbaTransferFunction, PresetError> {
        let p = |value: f64, rgb: [f64; 3], alpha: f64| TransferPoint {
            value,
            rgb: Rgb::from_array(rgb),
            alpha,
        };
        let points = match self {
            Preset::Auto => relative(data, &AUTO),
            Preset::MriBrain => relative(data, &BRAIN),
            // The skin shell: the partial-volume voxels between air and tissue (-600..-150 HU) are denser than the
            // tissue inside, so the surface shows as a translucent skin over what it covers.
            Preset::CtSkin => vec![
                p(-1000.0, CLEAR, 0.0),
                p(-600.0, CLEAR, 0.0),
                p(-400.0, SKIN, 0.2),
                p(-150.0, SKIN, 0.04),
                p(0.0, TISSUE, 0.004),
                p(150.0, TISSUE, 0.006),
                p(300.0, BONE, 0.25),
                p(1000.0, BONE, 0.5),
                p(3000.0, BONE, 0.6),
            ],
            Preset::CtBone => vec![
                p(-1000.0, CLEAR, 0.0),
                p(150.0, CLEAR, 0.0),
                p(300.0, [0.9, 0.82, 0.7], 0.15),
                p(700.0, BONE, 0.5),
                p(3000.0, BONE, 0.7),
            ],
            Preset::CtVessels => vec![
                p(-1000.0, CLEAR, 0.0),
                p(120.0, CLEAR, 0.0),
                p(200.0, BLOOD, 0.15),
                p(400.0, [0.95, 0.22, 0.15], 0.3),
                p(550.0, [0.9, 0.88, 0.8], 0.02),
                p(3000.0, [0.95, 0.93, 0.88], 0.04),
            ],
        };
        Ok(RgbaTransferFunction::new(points)?)
    }

    /// The preset's material map as (data value, library material name), where it has one (the CT presets).
    pub fn material_points(self) -> Option<Vec<(f64, &'static str)>> {
        match self {
            Preset::Auto | Preset::MriBrain => None,
            Preset::CtSkin => Some(vec![
                (-1000.0, "air"),
                (-600.0, "air"),
                (-300.0, "soft-tissue"),
                (150.0, "soft-tissue"),
                (300.0, "bone"),
            ]),
            Preset::CtBone => Some(vec![(-1000.0, "air"), (150.0, "air"), (300.0, "bone")]),
            Preset::CtVessels => Some(vec![
                (-1000.0, "air"),
                (120.0, "air"),
                (200.0, "haemoglobin"),
                (400.0, "haemoglobin"),
                (550.0, "bone"),
            ]),
        }
    }
}

/// A transfer function relative to the data: `(fraction of the tissue's voxels, colour, alpha weight)`; the
/// tissue is everything on the far side of the background's edge, positions are its percentiles, and the weights
/// scale between a translucent and a dense alpha chosen by the volume's depth.
struct Relative {
    points: &'static [(f64, [f64; 3], f64)],
}

const AUTO: Relative = Relative {
    points: &[
        (0.05, [0.75, 0.35, 0.3], 0.1),
        (0.5, [0.9, 0.6, 0.5], 1.0),
        (0.9, [0.97, 0.85, 0.72], 2.0),
        (0.99, BONE, 12.0),
    ],
};

const BRAIN: Relative = Relative {
    points: &[
        (0.2, CLEAR, 0.0),
        (0.35, [0.8, 0.45, 0.45], 0.6),
        (0.7, [0.95, 0.8, 0.7], 1.5),
        (0.95, [1.0, 0.95, 0.88], 2.0),
        (0.995, [1.0, 0.95, 0.88], 0.3),
    ],
};

fn relative(data: &DataSummary, shape: &Relative) -> Vec<TransferPoint> {
    let h = &data.histogram;
    let n = h.counts().len();
    let bg = h.background();
    let (lo, hi) = h.range();
    let p = |value: f64, rgb: [f64; 3], alpha: f64| TransferPoint {
        value,
        rgb: Rgb::from_array(rgb),
        alpha,
    };
    // The tissue lies on the side of the background with more voxels.
    let above = h.total(bg.end..n);
    let below = h.total(0..bg.start);
    // Translucent: the common tissue lets ~40 % through over half the depth; the weights scale it.
    let depth = data.depth_steps.max(2.0);
    let base = 1.0 - 0.4f64.powf(2.0 / depth);
    let alpha = |w: f64| (base * w).clamp(0.0, 0.9);
    let mut points = Vec::new();
    if above == 0 && below == 0 {
        // Only background (a constant volume): a faint grey everywhere, so its box still shows.
        points.push(p(lo, [0.8; 3], alpha(1.0)));
        if hi > lo {
            points.push(p(hi, [0.8; 3], alpha(1.0)));
        }
        return points;
    }
    let (edge, far, bins) = if above >= below {
        (h.value_at(bg.end as f64), hi, bg.end..n)
    } else {
        (h.value_at(bg.start as f64), lo, 0..bg.start)
    };
    let ascending = above >= below;
    points.push(p(edge, CLEAR, 0.0));
    points.push(p(if ascending { lo } else { hi }, CLEAR, 0.0));
    for &(f, rgb, w) in shape.points {
        let v = if ascending {
            h.percentile(bins.clone(), f)
        } else {
            h.percentile(bins.clone(), 1.0 - f)
        };
        points.push(p(v, rgb, alpha(w)));
    }
    if let Some(&(_, rgb, w)) = shape.points.last() {
        points.push(p(far, rgb, alpha(w)));
    }
    points.sort_by(|a, b| a.value.total_cmp(&b.value));
    // Percentiles may coincide (narrow data): keep the first of equal values, so values strictly increase.
    points.dedup_by(|b, a| b.value <= a.value);
    points
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(counts: Vec<u64>, lo: f64, hi: f64, kind: DataKind) -> DataSummary {
        DataSummary {
            histogram: Histogram::new(counts, lo, hi).unwrap(),
            kind,
            depth_steps: 256.0,
        }
    }

    /// A CT-like histogram over -1024..3071 HU in 512 bins: air dominant, fat, soft tissue, bone.
    fn ct_counts() -> Vec<u64> {
        let mut c = vec![0u64; 512];
        let bin = |hu: f64| ((hu + 1024.0) / 4096.0 * 512.0) as usize;
        for (hu, n, w) in [
            (-1000.0, 500_000, 3),
            (-100.0, 30_000, 4),
            (40.0, 200_000, 4),
            (900.0, 20_000, 40),
        ] {
            for k in 0..w {
                c[bin(hu) + k] += n / w as u64;
            }
        }
        c
    }

    #[test]
    fn background_is_the_dominant_peak() {
        let h = Histogram::new(ct_counts(), -1024.0, 3072.0).unwrap();
        let bg = h.background();
        let (a, b) = (h.value_at(bg.start as f64), h.value_at(bg.end as f64));
        assert!(a <= -1000.0 && b > -1000.0 && b < -200.0, "{a} {b}");
        // Padding at -3024 with air at -1000 behind it: both are background.
        let mut c = vec![0u64; 256];
        c[0] = 400_000; // padding
        c[63] = 300_000; // air, a quarter of the range on
        c[130] = 100_000; // tissue
        let h = Histogram::new(c, -3024.0, 3000.0).unwrap();
        let bg = h.background();
        assert!(bg.end > 63 && bg.end <= 130, "{bg:?}");
        // A noisy MRI background: a Rayleigh-like tail down into a valley, then tissue.
        let mut c = vec![0u64; 100];
        for (i, v) in [50_000u64, 80_000, 40_000, 12_000, 5_000, 2_500, 2_000]
            .iter()
            .enumerate()
        {
            c[i] = *v;
        }
        for (i, v) in c.iter_mut().enumerate().skip(7).take(60) {
            *v = 3_000 + (i as u64 % 7) * 100;
        }
        let bg = Histogram::new(c, 0.0, 1000.0).unwrap().background();
        assert_eq!(bg.start, 0);
        assert!((5..=7).contains(&bg.end), "{bg:?}");
    }

    #[test]
    fn auto_makes_the_background_clear_and_the_structure_visible() {
        let data = summary(ct_counts(), -1024.0, 3072.0, DataKind::Other);
        let tf = Preset::Auto.transfer_function(&data).unwrap();
        assert_eq!(tf.eval(-1000.0).1, 0.0, "air is clear");
        let (_, soft) = tf.eval(40.0);
        let (_, bone) = tf.eval(900.0);
        assert!(soft > 0.0 && soft < 0.03, "soft tissue translucent: {soft}");
        assert!(bone > 5.0 * soft, "bone denser: {bone} vs {soft}");
        // Over the depth of the volume, soft tissue neither vanishes nor blocks everything.
        let through = (1.0 - soft).powf(128.0);
        assert!((0.05..0.8).contains(&through), "{through}");
        // Background at the top of the range (inverted data): the ramp goes downwards.
        let mut c = ct_counts();
        c.reverse();
        let tf = Preset::Auto
            .transfer_function(&summary(c, 0.0, 4096.0, DataKind::Other))
            .unwrap();
        assert_eq!(tf.eval(4060.0).1, 0.0, "air is clear");
        assert!(tf.eval(4096.0 - (1064.0 / 4096.0) * 4096.0).1 > 0.0);
        // Degenerate histograms still give valid transfer functions.
        for (counts, lo, hi) in [
            (vec![10], 5.0, 5.0),
            (vec![0, 0, 0], 0.0, 1.0),
            (vec![1, 0, 0, 1], 0.0, 1.0),
        ] {
            Preset::Auto
                .transfer_function(&summary(counts, lo, hi, DataKind::Other))
                .unwrap();
        }
    }

    #[test]
    fn ct_presets_pick_their_tissue() {
        let data = summary(ct_counts(), -1024.0, 3072.0, DataKind::Ct);
        let at = |p: Preset, hu: f64| p.transfer_function(&data).unwrap().eval(hu).1;
        assert_eq!(at(Preset::CtBone, 40.0), 0.0);
        assert!(at(Preset::CtBone, 900.0) > 0.3);
        assert!(
            at(Preset::CtSkin, -300.0) > at(Preset::CtSkin, 40.0),
            "the skin shell is denser than tissue"
        );
        assert!(at(Preset::CtVessels, 300.0) > 0.1 && at(Preset::CtVessels, 40.0) == 0.0);
        assert!(at(Preset::CtVessels, 900.0) < 0.05, "bone faint under vessels");
        for p in [Preset::CtSkin, Preset::CtBone, Preset::CtVessels] {
            let m = p.material_points().unwrap();
            assert!(m.windows(2).all(|w| w[0].0 < w[1].0), "{p:?}");
            for (_, name) in m {
                assert!(crate::material::by_name(name).is_some(), "{name}");
            }
            assert!(p.suits(DataKind::Ct) && !p.suits(DataKind::Mri) && !p.suits(DataKind::Other));
        }
    }

    #[test]
    fn mri_brain_clears_background_and_csf() {
        // Background at 0, CSF dark, grey matter, white matter, a little bright fat.
        let mut c = vec![0u64; 200];
        c[0] = 600_000;
        c[1] = 100_000;
        for (range, n) in [(20..40, 2_000), (60..90, 8_000), (100..130, 9_000), (170..180, 1_000)] {
            c[range].iter_mut().for_each(|v| *v = n);
        }
        let data = summary(c, 0.0, 200.0, DataKind::Mri);
        let tf = Preset::MriBrain.transfer_function(&data).unwrap();
        assert_eq!(tf.eval(0.5).1, 0.0);
        assert_eq!(tf.eval(30.0).1, 0.0, "CSF clear");
        assert!(tf.eval(115.0).1 > tf.eval(75.0).1 && tf.eval(75.0).1 > 0.0);
        assert!(tf.eval(178.0).1 < tf.eval(115.0).1, "fat fainter than white matter");
        assert!(Preset::MriBrain.material_points().is_none());
    }

    #[test]
    fn kinds_and_defaults() {
        assert_eq!(DataKind::detect(Some("HU"), (-1024.0, 3071.0), false), DataKind::Ct);
        assert_eq!(DataKind::detect(Some("hu "), (0.0, 10.0), false), DataKind::Ct);
        assert_eq!(DataKind::detect(None, (-1024.0, 2000.0), true), DataKind::Ct);
        assert_eq!(DataKind::detect(None, (-1024.0, 2000.0), false), DataKind::Other);
        assert_eq!(DataKind::detect(None, (0.0, 800.0), true), DataKind::Mri);
        assert_eq!(DataKind::detect(Some("a.u."), (-1024.0, 800.0), true), DataKind::Mri);
        assert_eq!(Preset::default_for(DataKind::Ct), Preset::CtSkin);
        assert_eq!(Preset::default_for(DataKind::Mri), Preset::MriBrain);
        assert_eq!(Preset::default_for(DataKind::Other), Preset::Auto);
        for p in Preset::ALL {
            assert_eq!(Preset::from_name(p.name()), Some(p));
        }
        assert_eq!(Preset::from_name("ct-lungs"), None);
        assert!(Histogram::new(vec![], 0.0, 1.0).is_err());
        assert!(Histogram::new(vec![1], 1.0, 0.0).is_err());
        assert!(Histogram::new(vec![1], f64::NAN, 0.0).is_err());
    }
}
