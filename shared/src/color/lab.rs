//! CIELAB (CIE 1976 L*a*b*) and the CIEDE2000 colour difference.
//!
//! CIEDE2000 follows Sharma, Wu and Dalal, "The CIEDE2000 Color-Difference Formula: Implementation Notes,
//! Supplementary Test Data, and Mathematical Observations", Color Res. Appl. 30(1), 2005, with kL = kC = kH = 1, and
//! is tested against all 34 pairs of their Table 1.

use super::{srgb_white, Rgb, Srgb8, Xyz};

/// A CIELAB colour (L* in [0, 100] for colours between black and the reference white).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Lab {
    pub l: f64,
    pub a: f64,
    pub b: f64,
}

/// (6/29)^3: below it, CIELAB's cube root is replaced by a line, which also keeps negative XYZ finite.
const DELTA: f64 = 6.0 / 29.0;

fn lab_f(t: f64) -> f64 {
    if t > DELTA * DELTA * DELTA {
        t.cbrt()
    } else {
        t / (3.0 * DELTA * DELTA) + 4.0 / 29.0
    }
}

/// Derivative of [`lab_f`], for solvers that fit in CIELAB.
pub(crate) fn lab_f_derivative(t: f64) -> f64 {
    if t > DELTA * DELTA * DELTA {
        1.0 / (3.0 * t.cbrt() * t.cbrt())
    } else {
        1.0 / (3.0 * DELTA * DELTA)
    }
}

impl Lab {
    pub const fn new(l: f64, a: f64, b: f64) -> Self {
        Self { l, a, b }
    }

    /// CIELAB of `xyz` relative to the reference white `white` (both on the same scale, e.g. white Y = 1).
    pub fn from_xyz(xyz: Xyz, white: Xyz) -> Self {
        let fx = lab_f(xyz.x / white.x);
        let fy = lab_f(xyz.y / white.y);
        let fz = lab_f(xyz.z / white.z);
        Self::new(116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz))
    }

    /// CIELAB of a linear sRGB colour, relative to the sRGB white (D65, 2-degree).
    pub fn from_linear_rgb(rgb: Rgb) -> Self {
        Self::from_xyz(rgb.to_xyz(), srgb_white())
    }

    /// CIELAB of an 8-bit sRGB pixel, relative to the sRGB white (D65, 2-degree): what image comparison uses.
    pub fn from_srgb8(c: Srgb8) -> Self {
        Self::from_linear_rgb(c.to_linear())
    }

    /// Euclidean distance (CIE 1976 Delta E*ab).
    pub fn delta_e76(self, o: Lab) -> f64 {
        ((self.l - o.l).powi(2) + (self.a - o.a).powi(2) + (self.b - o.b).powi(2)).sqrt()
    }
}

/// CIEDE2000 colour difference between two CIELAB colours (kL = kC = kH = 1). Symmetric; 0 for equal colours.
pub fn ciede2000(x: Lab, y: Lab) -> f64 {
    const POW25_7: f64 = 6_103_515_625.0; // 25^7
    let c1 = x.a.hypot(x.b);
    let c2 = y.a.hypot(y.b);
    let c_mean = 0.5 * (c1 + c2);
    let c_mean7 = c_mean.powi(7);
    let g = 0.5 * (1.0 - (c_mean7 / (c_mean7 + POW25_7)).sqrt());
    let a1 = (1.0 + g) * x.a;
    let a2 = (1.0 + g) * y.a;
    let c1p = a1.hypot(x.b);
    let c2p = a2.hypot(y.b);
    // Hue angles in degrees, [0, 360); an achromatic colour has hue 0 by convention.
    let hue = |b: f64, a: f64| {
        if b == 0.0 && a == 0.0 {
            0.0
        } else {
            let h = b.atan2(a).to_degrees();
            if h < 0.0 {
                h + 360.0
            } else {
                h
            }
        }
    };
    let h1 = hue(x.b, a1);
    let h2 = hue(y.b, a2);

    let dl = y.l - x.l;
    let dc = c2p - c1p;
    let chroma_product = c1p * c2p;
    let dh_angle = if chroma_product == 0.0 {
        0.0
    } else {
        let d = h2 - h1;
        if d > 180.0 {
            d - 360.0
        } else if d < -180.0 {
            d + 360.0
        } else {
            d
        }
    };
    let dh = 2.0 * chroma_product.sqrt() * (0.5 * dh_angle).to_radians().sin();

    let l_mean = 0.5 * (x.l + y.l);
    let cp_mean = 0.5 * (c1p + c2p);
    let h_mean = if chroma_product == 0.0 {
        h1 + h2
    } else if (h1 - h2).abs() <= 180.0 {
        0.5 * (h1 + h2)
    } else if h1 + h2 < 360.0 {
        0.5 * (h1 + h2 + 360.0)
    } else {
        0.5 * (h1 + h2 - 360.0)
    };
    let t = 1.0 - 0.17 * (h_mean - 30.0).to_radians().cos()
        + 0.24 * (2.0 * h_mean).to_radians().cos()
        + 0.32 * (3.0 * h_mean + 6.0).to_radians().cos()
        - 0.20 * (4.0 * h_mean - 63.0).to_radians().cos();
    let d_theta = 30.0 * (-((h_mean - 275.0) / 25.0).powi(2)).exp();
    let cp_mean7 = cp_mean.powi(7);
    let rc = 2.0 * (cp_mean7 / (cp_mean7 + POW25_7)).sqrt();
    let l50 = (l_mean - 50.0).powi(2);
    let sl = 1.0 + 0.015 * l50 / (20.0 + l50).sqrt();
    let sc = 1.0 + 0.045 * cp_mean;
    let sh = 1.0 + 0.015 * cp_mean * t;
    let rt = -(2.0 * d_theta).to_radians().sin() * rc;
    let (tl, tc, th) = (dl / sl, dc / sc, dh / sh);
    // The rotation term can make the sum slightly negative for nearly equal colours; never return NaN for that.
    (tl * tl + tc * tc + th * th + rt * tc * th).max(0.0).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Sharma, Wu, Dalal (2005), Table 1: L1, a1, b1, L2, a2, b2, Delta E00.
    const SHARMA: [[f64; 7]; 34] = [
        [50.0000, 2.6772, -79.7751, 50.0000, 0.0000, -82.7485, 2.0425],
        [50.0000, 3.1571, -77.2803, 50.0000, 0.0000, -82.7485, 2.8615],
        [50.0000, 2.8361, -74.0200, 50.0000, 0.0000, -82.7485, 3.4412],
        [50.0000, -1.3802, -84.2814, 50.0000, 0.0000, -82.7485, 1.0000],
        [50.0000, -1.1848, -84.8006, 50.0000, 0.0000, -82.7485, 1.0000],
        [50.0000, -0.9009, -85.5211, 50.0000, 0.0000, -82.7485, 1.0000],
        [50.0000, 0.0000, 0.0000, 50.0000, -1.0000, 2.0000, 2.3669],
        [50.0000, -1.0000, 2.0000, 50.0000, 0.0000, 0.0000, 2.3669],
        [50.0000, 2.4900, -0.0010, 50.0000, -2.4900, 0.0009, 7.1792],
        [50.0000, 2.4900, -0.0010, 50.0000, -2.4900, 0.0010, 7.1792],
        [50.0000, 2.4900, -0.0010, 50.0000, -2.4900, 0.0011, 7.2195],
        [50.0000, 2.4900, -0.0010, 50.0000, -2.4900, 0.0012, 7.2195],
        [50.0000, -0.0010, 2.4900, 50.0000, 0.0009, -2.4900, 4.8045],
        [50.0000, -0.0010, 2.4900, 50.0000, 0.0010, -2.4900, 4.8045],
        [50.0000, -0.0010, 2.4900, 50.0000, 0.0011, -2.4900, 4.7461],
        [50.0000, 2.5000, 0.0000, 50.0000, 0.0000, -2.5000, 4.3065],
        [50.0000, 2.5000, 0.0000, 73.0000, 25.0000, -18.0000, 27.1492],
        [50.0000, 2.5000, 0.0000, 61.0000, -5.0000, 29.0000, 22.8977],
        [50.0000, 2.5000, 0.0000, 56.0000, -27.0000, -3.0000, 31.9030],
        [50.0000, 2.5000, 0.0000, 58.0000, 24.0000, 15.0000, 19.4535],
        [50.0000, 2.5000, 0.0000, 50.0000, 3.1736, 0.5854, 1.0000],
        [50.0000, 2.5000, 0.0000, 50.0000, 3.2972, 0.0000, 1.0000],
        [50.0000, 2.5000, 0.0000, 50.0000, 1.8634, 0.5757, 1.0000],
        [50.0000, 2.5000, 0.0000, 50.0000, 3.2592, 0.3350, 1.0000],
        [60.2574, -34.0099, 36.2677, 60.4626, -34.1751, 39.4387, 1.2644],
        [63.0109, -31.0961, -5.8663, 62.8187, -29.7946, -4.0864, 1.2630],
        [61.2901, 3.7196, -5.3901, 61.4292, 2.2480, -4.9620, 1.8731],
        [35.0831, -44.1164, 3.7933, 35.0232, -40.0716, 1.5901, 1.8645],
        [22.7233, 20.0904, -46.6940, 23.0331, 14.9730, -42.5619, 2.0373],
        [36.4612, 47.8580, 18.3852, 36.2715, 50.5065, 21.2231, 1.4146],
        [90.8027, -2.0831, 1.4410, 91.1528, -1.6435, 0.0447, 1.4441],
        [90.9257, -0.5406, -0.9208, 88.6381, -0.8985, -0.7239, 1.5381],
        [6.7747, -0.2908, -2.4247, 5.8714, -0.0985, -2.2286, 0.6377],
        [2.0776, 0.0795, -1.1350, 0.9033, -0.0636, -0.5514, 0.9082],
    ];

    #[test]
    fn ciede2000_matches_sharma_table_both_ways() {
        for (i, r) in SHARMA.iter().enumerate() {
            let x = Lab::new(r[0], r[1], r[2]);
            let y = Lab::new(r[3], r[4], r[5]);
            let d = ciede2000(x, y);
            let e = ciede2000(y, x);
            assert!((d - r[6]).abs() < 1e-4, "pair {}: {d} vs {}", i + 1, r[6]);
            assert!((e - r[6]).abs() < 1e-4, "pair {} reversed: {e} vs {}", i + 1, r[6]);
        }
    }

    #[test]
    fn ciede2000_of_equal_colours_is_zero() {
        for c in [
            Lab::new(50.0, 0.0, 0.0),
            Lab::new(0.0, 0.0, 0.0),
            Lab::new(70.0, -30.0, 60.0),
        ] {
            assert_eq!(ciede2000(c, c), 0.0);
        }
    }

    #[test]
    fn white_and_black_have_the_expected_lab() {
        let w = Lab::from_srgb8(Srgb8([255, 255, 255]));
        assert!(
            (w.l - 100.0).abs() < 1e-9 && w.a.abs() < 1e-9 && w.b.abs() < 1e-9,
            "{w:?}"
        );
        let k = Lab::from_srgb8(Srgb8([0, 0, 0]));
        assert!(k.l.abs() < 1e-9 && k.a.abs() < 1e-9 && k.b.abs() < 1e-9, "{k:?}");
        // Black to white is 100 in CIEDE2000 (ICC HDR WG reference data).
        assert!((ciede2000(w, k) - 100.0).abs() < 1e-4);
    }

    #[test]
    fn srgb_mid_grey_lab() {
        // sRGB 119/255 is close to L* = 50 (a common reference point); grey has a = b = 0 by construction.
        let g = Lab::from_srgb8(Srgb8([119, 119, 119]));
        assert!((g.l - 50.0).abs() < 0.1, "{g:?}");
        // Pure sRGB red, by the standard matrix and D65 white: L* 53.24, a* 80.09, b* 67.20 (to rounding of the
        // 4-digit matrix).
        let r = Lab::from_srgb8(Srgb8([255, 0, 0]));
        assert!(
            (r.l - 53.24).abs() < 0.05 && (r.a - 80.09).abs() < 0.2 && (r.b - 67.20).abs() < 0.2,
            "{r:?}"
        );
    }

    #[test]
    fn lab_is_finite_for_negative_xyz() {
        let lab = Lab::from_xyz(Xyz::new(-0.1, -0.2, 0.3), srgb_white());
        assert!(lab.l.is_finite() && lab.a.is_finite() && lab.b.is_finite());
    }
}
