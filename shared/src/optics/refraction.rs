//! Refraction and total internal reflection at interfaces of the index of refraction (the paper's eqs. 8 and 9).
//!
//! The interface normal is the gradient of the scalar field, re-oriented against the ray: `n = -sign(d.g) g / |g|`,
//! so `d.n <= 0`. With `eta = n_from / n_to` and the radicand `k = 1 - eta^2 (1 - (d.n)^2)`:
//!
//! ```text
//! k > 0:   t = eta d - (eta (d.n) + sqrt(k)) n      (eq. 8, refraction)
//! k <= 0:  r = d - 2 (d.n) n                        (eq. 9, total internal reflection)
//! ```
//!
//! `k == 0` is the critical angle itself, where the transmitted ray would run along the interface; it counts as
//! reflection so that a ray never gets stuck travelling inside an interface.

use glam::Vec3;

/// How many total internal reflections a ray may undergo before the renderer stops following it (the paper limits
/// the number so that rays trapped in a dense medium terminate).
pub const DEFAULT_MAX_REFLECTIONS: u32 = 5;

/// Outcome of a ray meeting a (possible) interface. Carried directions are unit length and finite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Interaction {
    /// Transmitted into the new medium with this direction.
    Refracted(Vec3),
    /// Reflected back into the old medium with this direction.
    TotalInternalReflection(Vec3),
    /// No interface (equal indices, zero or non-finite gradient, or invalid input): the direction is unchanged.
    NoInterface,
}

impl Interaction {
    /// The outgoing direction, `incoming` when there is no interface.
    pub fn direction(self, incoming: Vec3) -> Vec3 {
        match self {
            Interaction::Refracted(d) | Interaction::TotalInternalReflection(d) => d,
            Interaction::NoInterface => incoming,
        }
    }
}

/// Refracts (or totally reflects) direction `dir` at an interface with normal along `gradient`, going from a medium
/// of index `n_from` into one of index `n_to`. `dir` need not be normalised. Indices that are not finite and > 0
/// give [`Interaction::NoInterface`].
pub fn refract(dir: Vec3, gradient: Vec3, n_from: f32, n_to: f32) -> Interaction {
    let valid_index = |n: f32| n.is_finite() && n > 0.0;
    if !valid_index(n_from) || !valid_index(n_to) || n_from == n_to || !dir.is_finite() || !gradient.is_finite() {
        return Interaction::NoInterface;
    }
    let d = dir.normalize_or_zero();
    let g = gradient.normalize_or_zero();
    if d == Vec3::ZERO || g == Vec3::ZERO {
        return Interaction::NoInterface;
    }
    let n = if d.dot(g) > 0.0 { -g } else { g };
    let cos_i = d.dot(n); // <= 0
    let eta = n_from / n_to;
    let k = 1.0 - eta * eta * (1.0 - cos_i * cos_i);
    if k <= 0.0 {
        let r = d - 2.0 * cos_i * n;
        // r is a reflection of a unit vector, so it cannot be near zero; renormalise only to undo rounding.
        Interaction::TotalInternalReflection(r.normalize())
    } else {
        let t = eta * d - (eta * cos_i + k.sqrt()) * n;
        // |t| = 1 analytically and t.n = -sqrt(k) < 0, so t is never zero.
        Interaction::Refracted(t.normalize())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn unit(v: [f32; 3]) -> Option<Vec3> {
        let v = Vec3::from_array(v);
        (v.length() > 0.1).then(|| v.normalize())
    }

    /// Direction at `angle_deg` from the normal `-Y` (i.e. travelling downwards through a horizontal interface).
    fn incident(angle_deg: f64) -> Vec3 {
        let (s, c) = angle_deg.to_radians().sin_cos();
        Vec3::new(s as f32, -c as f32, 0.0)
    }

    fn sin_to(v: Vec3, normal: Vec3) -> f32 {
        v.cross(normal.normalize()).length()
    }

    fn vec3() -> impl Strategy<Value = [f32; 3]> {
        [-1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0]
    }

    proptest! {
        #[test]
        fn outputs_are_unit_and_snell_holds(d in vec3(), g in vec3(), n1 in 1.0f32..2.5, n2 in 1.0f32..2.5,
                                           gscale in 1e-3f32..1e3) {
            let (Some(d), Some(g)) = (unit(d), unit(g)) else { return Ok(()) };
            let g = g * gscale;
            match refract(d, g, n1, n2) {
                Interaction::Refracted(t) => {
                    prop_assert!((t.length() - 1.0).abs() < 1e-5);
                    prop_assert!((n1 * sin_to(d, g) - n2 * sin_to(t, g)).abs() < 1e-4);
                    // Transmitted: continues to the same side of the interface.
                    prop_assert!(t.dot(g) * d.dot(g) >= -1e-6);
                    // Coplanar with d and the normal.
                    prop_assert!(t.dot(d.cross(g).normalize_or_zero()).abs() < 1e-4);
                }
                Interaction::TotalInternalReflection(r) => {
                    prop_assert!(n1 > n2);
                    prop_assert!((r.length() - 1.0).abs() < 1e-5);
                    prop_assert!(n1 / n2 * sin_to(d, g) >= 1.0 - 1e-5);
                    // Mirror: same tangential part, flipped normal part.
                    let gn = g.normalize();
                    prop_assert!((r.dot(gn) + d.dot(gn)).abs() < 1e-5);
                }
                Interaction::NoInterface => prop_assert!(n1 == n2),
            }
        }

        #[test]
        fn reversible(d in vec3(), g in vec3(), n1 in 1.0f32..2.5, n2 in 1.0f32..2.5) {
            let (Some(d), Some(g)) = (unit(d), unit(g)) else { return Ok(()) };
            prop_assume!(n1 != n2);
            // Grazing incidence maps to the critical angle on the way back, where the reverse map's derivative
            // is infinite: f32 rounding there is amplified beyond any fixed tolerance (found by proptest, kept in
            // proptest-regressions/optics/refraction.txt). Skip the last degree.
            prop_assume!(d.dot(g).abs() > 0.02);
            if let Interaction::Refracted(t) = refract(d, g, n1, n2) {
                // Near-grazing transmission is ill-conditioned in f32; skip the last 0.6 degrees.
                prop_assume!(t.dot(g).abs() > 0.01);
                // Light paths are reversible: sending -t back through the interface returns -d.
                let back = refract(-t, g, n2, n1);
                let Interaction::Refracted(b) = back else {
                    return Err(TestCaseError::fail(format!("reverse did not refract: {back:?}")));
                };
                prop_assert!((b + d).abs().max_element() < 2e-4, "{b} vs {}", -d);
            }
        }
    }

    #[test]
    fn normal_incidence_passes_straight() {
        for g in [Vec3::Y, -Vec3::Y, Vec3::Y * 1e-12] {
            let Interaction::Refracted(t) = refract(-Vec3::Y, g, 1.0, 1.5) else {
                panic!()
            };
            assert!((t + Vec3::Y).length() < 1e-6);
        }
    }

    #[test]
    fn snell_known_angle() {
        // 45 degrees from air into glass (1.5): sin t = sin 45 / 1.5.
        let Interaction::Refracted(t) = refract(incident(45.0), Vec3::Y, 1.0, 1.5) else {
            panic!()
        };
        let expect = (45f64.to_radians().sin() / 1.5).asin();
        assert!((f64::from(t.x).asin() - expect).abs() < 1e-6);
        assert!(t.y < 0.0);
    }

    #[test]
    fn critical_angle() {
        let (n1, n2) = (1.5f32, 1.0f32);
        let critical = (f64::from(n2) / f64::from(n1)).asin().to_degrees();
        for below in [critical - 1e-2, critical - 0.5, critical - 10.0] {
            assert!(
                matches!(refract(incident(below), Vec3::Y, n1, n2), Interaction::Refracted(_)),
                "{below}"
            );
        }
        for beyond in [critical + 1e-2, critical + 0.5, 89.0] {
            let d = incident(beyond);
            let Interaction::TotalInternalReflection(r) = refract(d, Vec3::Y, n1, n2) else {
                panic!("{beyond}")
            };
            assert!((r - Vec3::new(d.x, -d.y, d.z)).length() < 1e-6);
        }
        // At the critical angle itself (to f32 rounding) the result is either reflection or a transmitted ray
        // running along the interface.
        match refract(incident(critical), Vec3::Y, n1, n2) {
            Interaction::TotalInternalReflection(_) => {}
            Interaction::Refracted(t) => assert!(t.y.abs() < 2e-3, "{t}"),
            Interaction::NoInterface => panic!("interface expected"),
        }
        // Into the denser medium there is no critical angle.
        assert!(matches!(
            refract(incident(89.9), Vec3::Y, n2, n1),
            Interaction::Refracted(_)
        ));
    }

    #[test]
    fn grazing_incidence() {
        // Along the interface: into a denser medium it bends through, into a thinner one it stays (reflection of a
        // tangent ray is the ray itself).
        let d = Vec3::X;
        let Interaction::Refracted(t) = refract(d, Vec3::Y, 1.0, 1.33) else {
            panic!()
        };
        assert!(t.is_finite() && (t.length() - 1.0).abs() < 1e-6);
        let sin_t = t.cross(Vec3::Y).length();
        assert!((sin_t - 1.0 / 1.33).abs() < 1e-5);
        let Interaction::TotalInternalReflection(r) = refract(d, Vec3::Y, 1.33, 1.0) else {
            panic!()
        };
        assert!((r - d).length() < 1e-6);
    }

    #[test]
    fn no_interface() {
        let d = Vec3::new(0.3, -0.9, 0.1);
        for (g, n1, n2) in [
            (Vec3::ZERO, 1.0, 1.5),
            (Vec3::NAN, 1.0, 1.5),
            (Vec3::new(f32::INFINITY, 0.0, 0.0), 1.0, 1.5),
            (Vec3::Y, 1.2, 1.2),
            (Vec3::Y, 0.0, 1.5),
            (Vec3::Y, 1.0, f32::NAN),
        ] {
            let i = refract(d, g, n1, n2);
            assert_eq!(i, Interaction::NoInterface);
            assert_eq!(i.direction(d), d);
        }
        assert_eq!(refract(Vec3::ZERO, Vec3::Y, 1.0, 1.5), Interaction::NoInterface);
        // Unnormalised input directions are fine.
        let Interaction::Refracted(t) = refract(d * 100.0, Vec3::Y, 1.0, 1.5) else {
            panic!()
        };
        assert!((t.length() - 1.0).abs() < 1e-6);
    }
}
