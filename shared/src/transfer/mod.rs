//! RGBA transfer functions for the classic (non-spectral) rendering mode.
//!
//! Control points are in **data units** (e.g. Hounsfield units; see [`crate::volume::Volume::to_data_units`]) so a
//! transfer function survives a change of the volume's storage type. Colour is linear sRGB, interpolated linearly
//! between points. Opacity `alpha` is the opacity of one sample at step length 1, measured in units of the smallest
//! voxel spacing; other step lengths use [`correct_opacity`]. Equivalently the medium has the continuous extinction
//! `tau = -ln(1 - alpha)` per unit length ([`alpha_to_extinction`]).

pub mod preintegration;
pub mod presets;

use crate::color::Rgb;

/// Errors validating transfer functions and building tables from them.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TransferError {
    #[error("transfer function needs at least one point")]
    Empty,
    #[error("transfer point {index}: {field} must be finite")]
    NonFinite { index: usize, field: &'static str },
    #[error("transfer point {index}: {field} must be in [0, 1], got {value}")]
    OutOfRange {
        index: usize,
        field: &'static str,
        value: f64,
    },
    #[error("transfer point {index}: value must be strictly greater than the previous point's")]
    NotIncreasing { index: usize },
    #[error("table size must be between 2 and {max}, got {got}", max = preintegration::MAX_TABLE_SIZE)]
    TableSize { got: usize },
    #[error("step must be finite and > 0, got {0}")]
    Step(f64),
    #[error("samples_per_cell must be between 1 and {max}, got {got}", max = preintegration::MAX_SAMPLES_PER_CELL)]
    SamplesPerCell { got: usize },
}

/// One control point.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TransferPoint {
    /// Scalar value in data units.
    pub value: f64,
    /// Linear sRGB, each channel in [0, 1].
    pub rgb: Rgb,
    /// Opacity of one sample at step length 1 (smallest voxel spacing), in [0, 1].
    pub alpha: f64,
}

/// A validated piecewise-linear RGBA transfer function. Deserialisation validates too.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "RawTransferFunction")]
pub struct RgbaTransferFunction {
    points: Vec<TransferPoint>,
}

#[derive(serde::Deserialize)]
struct RawTransferFunction {
    points: Vec<TransferPoint>,
}

impl TryFrom<RawTransferFunction> for RgbaTransferFunction {
    type Error = TransferError;
    fn try_from(raw: RawTransferFunction) -> Result<Self, TransferError> {
        RgbaTransferFunction::new(raw.points)
    }
}

impl RgbaTransferFunction {
    pub fn new(points: Vec<TransferPoint>) -> Result<Self, TransferError> {
        if points.is_empty() {
            return Err(TransferError::Empty);
        }
        for (index, p) in points.iter().enumerate() {
            if !p.value.is_finite() {
                return Err(TransferError::NonFinite { index, field: "value" });
            }
            for (field, v) in [
                ("rgb.r", p.rgb.r),
                ("rgb.g", p.rgb.g),
                ("rgb.b", p.rgb.b),
                ("alpha", p.alpha),
            ] {
                if !v.is_finite() {
                    return Err(TransferError::NonFinite { index, field });
                }
                if !(0.0..=1.0).contains(&v) {
                    return Err(TransferError::OutOfRange { index, field, value: v });
                }
            }
            if index > 0 && p.value <= points[index - 1].value {
                return Err(TransferError::NotIncreasing { index });
            }
        }
        Ok(Self { points })
    }

    pub fn points(&self) -> &[TransferPoint] {
        &self.points
    }

    /// Colour and single-sample opacity at `value` (data units): linear between points, the end points' values
    /// outside them. NaN evaluates as the lowest point.
    pub fn eval(&self, value: f64) -> (Rgb, f64) {
        let pts = &self.points;
        // Points are non-empty by construction.
        let (first, last) = (pts[0], pts[pts.len() - 1]);
        if value.is_nan() || value <= first.value {
            return (first.rgb, first.alpha);
        }
        if value >= last.value {
            return (last.rgb, last.alpha);
        }
        // First point strictly above value; 1 <= hi < len because of the checks above.
        let hi = pts.partition_point(|p| p.value <= value);
        let (a, b) = (pts[hi - 1], pts[hi]);
        let w = (value - a.value) / (b.value - a.value);
        let lerp = |x: f64, y: f64| x + (y - x) * w;
        (
            Rgb::new(lerp(a.rgb.r, b.rgb.r), lerp(a.rgb.g, b.rgb.g), lerp(a.rgb.b, b.rgb.b)),
            lerp(a.alpha, b.alpha),
        )
    }

    /// Continuous extinction per unit length (smallest voxel spacing) at `value`.
    pub fn extinction(&self, value: f64) -> f64 {
        alpha_to_extinction(self.eval(value).1)
    }

    /// A 1D lookup table of straight (non-premultiplied) `[r, g, b, alpha]` at `size` normalised values
    /// `s_i = i / (size - 1)`, mapped to data units by `to_data_units` (for a GPU 1D texture: sample it at
    /// `(s * (size - 1) + 0.5) / size`).
    pub fn lookup_table(
        &self,
        size: usize,
        to_data_units: impl Fn(f64) -> f64,
    ) -> Result<Vec<[f32; 4]>, TransferError> {
        if !(2..=preintegration::MAX_TABLE_SIZE).contains(&size) {
            return Err(TransferError::TableSize { got: size });
        }
        Ok((0..size)
            .map(|i| {
                let (c, a) = self.eval(to_data_units(i as f64 / (size - 1) as f64));
                [c.r as f32, c.g as f32, c.b as f32, a as f32]
            })
            .collect())
    }
}

/// `-ln(1 - alpha)`: the extinction per unit length whose unit-length segment has opacity `alpha`. `alpha >= 1`
/// gives `+inf` (opaque at any positive length; `exp(-inf) = 0` keeps downstream arithmetic NaN-free as long as
/// lengths are > 0); `alpha <= 0` and NaN give 0.
pub fn alpha_to_extinction(alpha: f64) -> f64 {
    if alpha.is_nan() || alpha <= 0.0 {
        return 0.0;
    }
    if alpha >= 1.0 {
        return f64::INFINITY;
    }
    -(-alpha).ln_1p()
}

/// Opacity correction for a step of length `step` (units of the step the opacity was defined for):
/// `1 - (1 - alpha)^step`, evaluated as `-expm1(step * ln_1p(-alpha))` so that tiny steps and alphas near 1 keep
/// their precision. Non-positive or NaN inputs give 0; `alpha >= 1` gives 1 for any positive step.
pub fn correct_opacity(alpha: f64, step: f64) -> f64 {
    if alpha.is_nan() || step.is_nan() || alpha <= 0.0 || step <= 0.0 {
        return 0.0;
    }
    if alpha >= 1.0 {
        return 1.0;
    }
    -(step * (-alpha).ln_1p()).exp_m1()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pt(value: f64, rgb: [f64; 3], alpha: f64) -> TransferPoint {
        TransferPoint {
            value,
            rgb: Rgb::from_array(rgb),
            alpha,
        }
    }

    #[test]
    fn validation() {
        assert_eq!(RgbaTransferFunction::new(vec![]), Err(TransferError::Empty));
        let ok = pt(0.0, [0.5; 3], 0.5);
        assert!(RgbaTransferFunction::new(vec![ok]).is_ok());
        assert_eq!(
            RgbaTransferFunction::new(vec![ok, pt(0.0, [0.5; 3], 0.5)]),
            Err(TransferError::NotIncreasing { index: 1 })
        );
        assert_eq!(
            RgbaTransferFunction::new(vec![ok, pt(-1.0, [0.5; 3], 0.5)]),
            Err(TransferError::NotIncreasing { index: 1 })
        );
        assert_eq!(
            RgbaTransferFunction::new(vec![pt(f64::NAN, [0.5; 3], 0.5)]),
            Err(TransferError::NonFinite {
                index: 0,
                field: "value"
            })
        );
        assert_eq!(
            RgbaTransferFunction::new(vec![pt(0.0, [0.5, 1.5, 0.5], 0.5)]),
            Err(TransferError::OutOfRange {
                index: 0,
                field: "rgb.g",
                value: 1.5
            })
        );
        assert_eq!(
            RgbaTransferFunction::new(vec![pt(0.0, [0.5; 3], f64::INFINITY)]),
            Err(TransferError::NonFinite {
                index: 0,
                field: "alpha"
            })
        );
        let msg = TransferError::OutOfRange {
            index: 2,
            field: "alpha",
            value: -0.1,
        }
        .to_string();
        assert!(msg.contains("alpha") && msg.contains('2'));
    }

    #[test]
    fn eval_is_piecewise_linear_and_clamped() {
        let tf = RgbaTransferFunction::new(vec![
            pt(-100.0, [0.0, 0.0, 0.0], 0.0),
            pt(100.0, [1.0, 0.5, 0.0], 0.8),
            pt(300.0, [0.0, 0.0, 1.0], 0.4),
        ])
        .unwrap();
        assert_eq!(tf.eval(-1e9), (Rgb::BLACK, 0.0));
        assert_eq!(tf.eval(f64::NAN), (Rgb::BLACK, 0.0));
        assert_eq!(tf.eval(1e9), (Rgb::new(0.0, 0.0, 1.0), 0.4));
        assert_eq!(tf.eval(100.0), (Rgb::new(1.0, 0.5, 0.0), 0.8));
        let (c, a) = tf.eval(0.0);
        assert!((c.r - 0.5).abs() < 1e-12 && (c.g - 0.25).abs() < 1e-12 && (a - 0.4).abs() < 1e-12);
        let (c, a) = tf.eval(250.0);
        assert!((c.r - 0.25).abs() < 1e-12 && (c.b - 0.75).abs() < 1e-12 && (a - 0.5).abs() < 1e-12);
        let single = RgbaTransferFunction::new(vec![pt(5.0, [0.2; 3], 0.3)]).unwrap();
        assert_eq!(single.eval(-3.0), single.eval(7.0));
        let lut = tf.lookup_table(3, |s| -100.0 + s * 400.0).unwrap();
        assert_eq!(lut[1], [1.0, 0.5, 0.0, 0.8]);
        assert!(tf.lookup_table(1, |s| s).is_err());
    }

    #[test]
    fn serde_round_trip_validates() {
        let tf = RgbaTransferFunction::new(vec![pt(0.0, [0.1, 0.2, 0.3], 0.4), pt(1.0, [1.0; 3], 1.0)]).unwrap();
        let json = serde_json::to_string(&tf).unwrap();
        let back: RgbaTransferFunction = serde_json::from_str(&json).unwrap();
        assert_eq!(back, tf);
        let bad = r#"{"points":[{"value":1.0,"rgb":{"r":0,"g":0,"b":0},"alpha":0.5},
                                {"value":0.0,"rgb":{"r":0,"g":0,"b":0},"alpha":0.5}]}"#;
        let err = serde_json::from_str::<RgbaTransferFunction>(bad).unwrap_err();
        assert!(err.to_string().contains("value must be strictly greater"), "{err}");
    }

    #[test]
    fn opacity_correction() {
        assert_eq!(correct_opacity(0.3, 1.0), 0.3);
        assert!((correct_opacity(0.3, 2.0) - 0.51).abs() < 1e-15);
        assert!((correct_opacity(0.5, 0.5) - (1.0 - 0.5f64.sqrt())).abs() < 1e-15);
        // Tiny step: 1 - (1-a)^h ~ -h ln(1-a), kept to full relative precision.
        let h = 1e-12;
        let expect = -h * (-0.3f64).ln_1p();
        assert!((correct_opacity(0.3, h) / expect - 1.0).abs() < 1e-12);
        // Alpha near 1.
        let a = 1.0 - 1e-12;
        assert!((correct_opacity(a, 0.5) - (1.0 - (1.0 - a).sqrt())).abs() < 1e-15);
        assert_eq!(correct_opacity(1.0, 1e-9), 1.0);
        assert_eq!(correct_opacity(0.0, 3.0), 0.0);
        assert_eq!(correct_opacity(0.5, 0.0), 0.0);
        assert_eq!(correct_opacity(f64::NAN, 1.0), 0.0);
        // Composing two half steps equals one full step.
        let half = correct_opacity(0.7, 0.5);
        assert!((1.0 - (1.0 - half) * (1.0 - half) - 0.7).abs() < 1e-15);
        assert_eq!(alpha_to_extinction(1.0), f64::INFINITY);
        assert!((alpha_to_extinction(1.0 - (-2.0f64).exp()) - 2.0).abs() < 1e-12);
    }
}
