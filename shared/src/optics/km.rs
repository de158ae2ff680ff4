//! The Kubelka-Munk two-flux model: reflectance and transmittance of a homogeneous layer with absorption `K` and
//! scattering `S` (both per unit length, 1/mm throughout this crate) and thickness `d` (mm), the composition of
//! layers and a layer over an opaque background (eqs. 1, 2 and 4 of Strengert et al.).
//!
//! Everything is generic over [`num_traits::Float`], so the CPU reference runs in `f64` and the same code in `f32`
//! matches what a GPU computes. The layer formula is the stable form of `shared/notes/optics-numerics.md`: it never
//! divides by `S`, never cancels in `a^2 - 1`, and never overflows `sinh`/`cosh`. In `f32` it stays within the
//! `f64` result by at most 1.63e-7 (absolute, R and T; under 3 ulp) over 20000 random cases with K, S log-uniform in
//! [1e-6, 1e6] (a tenth of them exactly 0) and d in [1e-6, 1e3], evaluated at the same (f32-rounded) inputs, with no
//! NaN; see the test `f32_matches_f64_reference`.

use num_traits::Float;

/// Reflectance and transmittance of a layer for diffuse light, both in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Layer<F> {
    pub r: F,
    pub t: F,
}

impl<F: Float> Layer<F> {
    /// A layer that is not there: reflects nothing and lets everything through (the identity of [`compose`]).
    pub fn empty() -> Self {
        Self {
            r: F::zero(),
            t: F::one(),
        }
    }

    /// The fraction absorbed, `1 - R - T`, computed from the complements (never negative).
    pub fn absorbed(&self) -> F {
        ((F::one() - self.r) - self.t).max(F::zero())
    }
}

/// Largest K, S (1/mm) and d (mm) the formulas see: larger values are clamped so that no product overflows even in
/// `f32` ((K + S) d <= 2e36 < f32::MAX). Such layers are opaque long before these limits, so nothing visible changes.
const MAX_COEFF: f64 = 1e30;
const MAX_THICKNESS: f64 = 1e6;

/// Below this `x = beta d` the ratio `tanh(x)/x` is taken from its series, which avoids 0/0 at x = 0 and keeps
/// full precision (the first omitted term, 17x^6/315, is below 1e-19).
const SERIES_BELOW: f64 = 1e-3;

/// A small `f64` literal as `F`. Every `Float` type represents these, so the conversion cannot fail.
fn lit<F: Float>(x: f64) -> F {
    F::from(x).unwrap_or_else(|| unreachable!("Float types represent small literals"))
}

/// Maps NaN and negative values to 0 and caps huge ones, so that no input produces NaN.
fn sanitize<F: Float>(v: F, max: f64) -> F {
    if v > F::zero() {
        v.min(lit(max))
    } else {
        F::zero()
    }
}

fn clamp01<F: Float>(v: F) -> F {
    // `max`/`min` ignore a NaN operand, so this also maps NaN to 0.
    v.max(F::zero()).min(F::one())
}

/// `beta = sqrt(K (K + 2S))`, taken as a product of square roots so that it cannot overflow for large K, S.
fn beta<F: Float>(k: F, s: F) -> F {
    k.sqrt() * (k + s + s).sqrt()
}

/// Eq. (2): reflectance and transmittance of one layer with absorption `k` (1/mm), scattering `s` (1/mm) and
/// thickness `d` (mm), in the stable form of the notes:
///
/// ```text
/// beta = sqrt(K (K + 2S)),  x = beta d,  t = tanh(x)/x,  sech = 2 e^-x / (1 + e^-2x)
/// den = 1 + (K + S) d t,    R = S d t / den,   T = sech / den
/// ```
///
/// Exact limits: `K = 0` gives `R = Sd/(1+Sd)`, `T = 1/(1+Sd)`; `S = 0` gives `R = 0`, `T = e^-Kd`; both zero give
/// the empty layer. Inputs are meant to be validated (finite, non-negative); NaN or negative ones are read as 0 and
/// values above 1e30 (K, S) or 1e6 mm (d) are clamped, so the result is never NaN. R and T are clamped to [0, 1].
pub fn layer<F: Float>(k: F, s: F, d: F) -> Layer<F> {
    let zero = F::zero();
    let one = F::one();
    let k = sanitize(k, MAX_COEFF);
    let s = sanitize(s, MAX_COEFF);
    let d = sanitize(d, MAX_THICKNESS);
    if d == zero || (k == zero && s == zero) {
        return Layer::empty();
    }
    if s == zero {
        // Pure absorber: Beer-Lambert, exactly.
        return Layer {
            r: zero,
            t: clamp01((-k * d).exp()),
        };
    }
    if k == zero {
        // Pure scatterer: nothing is lost, R + T = 1.
        let sd = s * d;
        let den = one + sd;
        return Layer {
            r: clamp01(sd / den),
            t: clamp01(one / den),
        };
    }
    let x = beta(k, s) * d;
    let t = if x < lit(SERIES_BELOW) {
        let x2 = x * x;
        one - x2 / lit(3.0) + x2 * x2 * lit(2.0 / 15.0)
    } else {
        x.tanh() / x
    };
    let e = (-x).exp();
    let sech = (e + e) / (one + e * e);
    let dt = d * t;
    let den = one + (k + s) * dt;
    Layer {
        r: clamp01(s * dt / den),
        t: clamp01(sech / den),
    }
}

/// `1 - a b` for `a, b` in [0, 1], from the complements so that it keeps its precision when both are close to 1.
fn one_minus_product<F: Float>(a: F, b: F) -> F {
    (F::one() - a) + a * (F::one() - b)
}

/// Eq. (1): the layer `top` lying on the layer `bottom`, light arriving from the top.
///
/// `R = R1 + T1^2 R2 / (1 - R1 R2)`, `T = T1 T2 / (1 - R1 R2)`. When `R1 = R2 = 1` exactly the denominator is 0;
/// the limit of two perfect reflectors is `R = 1`, `T = 0`, which is returned instead of NaN.
pub fn compose<F: Float>(top: Layer<F>, bottom: Layer<F>) -> Layer<F> {
    let den = one_minus_product(top.r, bottom.r);
    if den.is_nan() || den <= F::zero() {
        return Layer {
            r: F::one(),
            t: F::zero(),
        };
    }
    Layer {
        r: clamp01(top.r + top.t * top.t * bottom.r / den),
        t: clamp01(top.t * bottom.t / den),
    }
}

/// Eq. (4): reflectance of `layer` lying on an opaque background of reflectance `r_background`:
/// `R = R1 + T1^2 Rb / (1 - R1 Rb)`, 1 when both reflect perfectly.
pub fn over_background<F: Float>(layer: Layer<F>, r_background: F) -> F {
    let rb = clamp01(r_background);
    let den = one_minus_product(layer.r, rb);
    if den.is_nan() || den <= F::zero() {
        return F::one();
    }
    clamp01(layer.r + layer.t * layer.t * rb / den)
}

/// How a renderer puts a new layer behind the stack it has composed so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KmComposition {
    /// Exact for any stack: the stack's reflectance seen from behind meets the light the new layer reflects
    /// ([`Stack::then`]).
    #[default]
    Exact,
    /// The paper's eq. (1) applied to stacks as printed: the front reflectance stands where the back one belongs.
    /// Exact only for symmetric stacks (identical layers); kept to reproduce the paper's images.
    Paper,
}

/// A stack of layers lit from its front: reflectance seen from the front (`r_front`, where the light enters),
/// reflectance seen from behind (`r_back`) and transmittance (the same both ways). A stack of different layers is
/// not symmetric, so both reflectances are needed to put further layers or a background behind it exactly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stack<F> {
    pub r_front: F,
    pub r_back: F,
    pub t: F,
}

impl<F: Float> Stack<F> {
    /// Nothing yet: the identity of [`Stack::then`].
    pub fn empty() -> Self {
        Self::of(Layer::empty())
    }

    /// A homogeneous layer, which looks the same from both sides.
    pub fn of(layer: Layer<F>) -> Self {
        Self {
            r_front: layer.r,
            r_back: layer.r,
            t: layer.t,
        }
    }

    /// The same stack lit from the other side.
    pub fn flipped(self) -> Self {
        Self {
            r_front: self.r_back,
            r_back: self.r_front,
            t: self.t,
        }
    }

    /// `self` in front of `behind`. Exactly (the light `behind` reflects meets `self` from behind):
    ///
    /// ```text
    /// d = 1 - Rb1 Rf2,   Rf = Rf1 + T1^2 Rf2 / d,   Rb = Rb2 + T2^2 Rb1 / d,   T = T1 T2 / d
    /// ```
    ///
    /// With [`KmComposition::Paper`], `d = 1 - Rf1 Rf2` and the result is treated as symmetric (`Rb = Rf`), the
    /// paper's eq. (1). `1 - a b` is taken from complements and floored at `max(T1, T2)`, which every
    /// energy-conserving pair satisfies anyway; two perfect reflectors give `R = 1, T = 0`.
    pub fn then(self, behind: Self, composition: KmComposition) -> Self {
        let seen_from_behind = match composition {
            KmComposition::Exact => self.r_back,
            KmComposition::Paper => self.r_front,
        };
        // Physically d >= 1 - Rb1 >= T1 and d >= 1 - Rf2 >= T2; flooring d there changes nothing that conserves
        // energy, and keeps rounded inputs (R rounded up to 1 while T > 0) from blowing the terms up.
        let den = one_minus_product(seen_from_behind, behind.r_front).max(self.t.max(behind.t));
        if den.is_nan() || den <= F::zero() {
            // Both transmit nothing: each side sees only its own reflectance.
            return Self {
                r_front: clamp01(self.r_front),
                r_back: clamp01(behind.r_back),
                t: F::zero(),
            };
        }
        let r_front = clamp01(self.r_front + self.t * self.t * behind.r_front / den);
        let r_back = match composition {
            KmComposition::Exact => clamp01(behind.r_back + behind.t * behind.t * self.r_back / den),
            KmComposition::Paper => r_front,
        };
        Self {
            r_front,
            r_back,
            t: clamp01(self.t * behind.t / den),
        }
    }

    /// Eq. (4): reflectance of the stack over an opaque background of reflectance `r_background`,
    /// `R = Rf + T^2 Rg / (1 - Rb Rg)` (the paper's form puts `Rf` in the denominator).
    pub fn over_background(self, r_background: F, composition: KmComposition) -> F {
        let rg = clamp01(r_background);
        self.then(Self::of(Layer { r: rg, t: F::zero() }), composition).r_front
    }

    /// The most the reflectance seen from the front can still change by whatever lies behind (reflectance at most
    /// 1): `T^2 / (1 - Rb)`. Early ray termination compares this bound, not `T` alone: behind a strongly
    /// back-reflecting stack, `T = 1e-2` still leaves a change of up to `1e-4 / (1 - Rb)`.
    pub fn remaining_influence(&self) -> F {
        let room = F::one() - self.r_back;
        if room <= F::zero() {
            return if self.t > F::zero() { F::infinity() } else { F::zero() };
        }
        self.t * self.t / room
    }
}

/// Reflectance of an infinitely thick layer, `R_inf = S / (K + S + beta)` (no cancellation, unlike
/// `1 + K/S - sqrt((K/S)^2 + 2K/S)`). `K = 0, S > 0` gives 1. `S = 0` gives 0 for any K, including `K = S = 0`:
/// a medium that does not scatter sends nothing back, however thick it is (it is also the limit of an ever
/// thicker clear layer with nothing behind it).
pub fn r_infinity<F: Float>(k: F, s: F) -> F {
    let k = sanitize(k, MAX_COEFF);
    let s = sanitize(s, MAX_COEFF);
    if s == F::zero() {
        return F::zero();
    }
    clamp01(s / (k + s + beta(k, s)))
}

/// The Kubelka-Munk inverse: the ratio `K/S = (1 - R)^2 / (2R)` of a medium whose infinitely thick layer reflects
/// `r` (e.g. a measured reflectance of an opaque sample). `r` is clamped to [1e-6, 1] so that the ratio stays finite
/// (at most 5e5); a NaN `r` gives NaN, which material validation rejects.
pub fn k_over_s_from_r_infinity(r: f64) -> f64 {
    let r = r.clamp(1e-6, 1.0);
    (1.0 - r) * (1.0 - r) / (2.0 * r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_rng::XorShift;
    use proptest::prelude::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn exact_limits() {
        let (s, d) = (2.5, 0.8);
        let l = layer(0.0, s, d);
        assert!(close(l.r, s * d / (1.0 + s * d), 1e-15));
        assert!(close(l.t, 1.0 / (1.0 + s * d), 1e-15));
        let (k, d) = (3.0, 0.7);
        let l = layer(k, 0.0, d);
        assert_eq!(l.r, 0.0);
        assert!(close(l.t, (-k * d).exp(), 1e-16));
        assert_eq!(layer(0.0, 0.0, 5.0), Layer::empty());
        assert_eq!(layer(1.0, 1.0, 0.0), Layer::empty());
        assert_eq!(layer(0.0f32, 0.0, 5.0), Layer::empty());
        // The general branch agrees with the limits as K or S go to 0.
        let l = layer(1e-14, s, 0.8);
        assert!(close(l.r, s * 0.8 / (1.0 + s * 0.8), 1e-12));
        let l = layer(k, 1e-14, d);
        assert!(close(l.t, (-k * d).exp(), 1e-12) && l.r < 1e-13);
        // On both sides of the series threshold x = 1e-3 the layer matches the textbook form (a = (S+K)/S,
        // b = sqrt(a^2 - 1)), which is accurate to ~1e-13 at these moderate values.
        let classic = |k: f64, s: f64, d: f64| {
            let a = (s + k) / s;
            let b = (a * a - 1.0).sqrt();
            let (sh, ch) = ((b * s * d).sinh(), (b * s * d).cosh());
            (sh / (a * sh + b * ch), b / (a * sh + b * ch))
        };
        let (kk, s) = (1e-4, 0.3);
        let beta = (kk * (kk + 2.0 * s)).sqrt();
        for x in [0.9999e-3, 1.0001e-3] {
            let d = x / beta;
            let l = layer(kk, s, d);
            let (r, t) = classic(kk, s, d);
            assert!(close(l.r, r, 1e-12) && close(l.t, t, 1e-12), "{x}: {l:?} vs {r} {t}");
        }
    }

    #[test]
    fn r_infinity_limits_and_inverse() {
        assert_eq!(r_infinity(0.0, 3.0), 1.0);
        assert_eq!(r_infinity(3.0, 0.0), 0.0);
        assert_eq!(r_infinity(0.0, 0.0), 0.0);
        assert_eq!(r_infinity(0.0f32, 0.0f32), 0.0);
        // A very thick layer reflects R_inf.
        let (k, s) = (0.2, 1.5);
        assert!(close(layer(k, s, 1e3).r, r_infinity(k, s), 1e-14));
        for r in [1e-3, 0.05, 0.3, 0.5, 0.9, 0.999, 1.0] {
            let q = k_over_s_from_r_infinity(r);
            assert!(close(r_infinity(q * 2.0, 2.0), r, 1e-12), "{r}");
        }
        assert_eq!(k_over_s_from_r_infinity(0.0), k_over_s_from_r_infinity(1e-6));
        assert!(k_over_s_from_r_infinity(-1.0).is_finite());
        assert_eq!(k_over_s_from_r_infinity(2.0), 0.0);
        // No overflow for enormous coefficients, in either precision.
        assert!(close(r_infinity(1e30, 1e30), 1.0 / (2.0 + 3f64.sqrt()), 1e-12));
        assert!((r_infinity(1e30f32, 1e30f32) - 1.0 / (2.0 + 3f32.sqrt())).abs() < 1e-6);
    }

    #[test]
    fn huge_and_degenerate_inputs_never_give_nan() {
        let cases = [0.0, 1e-30, 1e-6, 1.0, 1e6, 1e30, 1e38, f64::INFINITY, f64::NAN, -1.0];
        for &k in &cases {
            for &s in &cases {
                for &d in &[0.0, 1e-6, 1.0, 1e3, 1e9, f64::INFINITY, f64::NAN] {
                    let l = layer(k, s, d);
                    assert!(
                        (0.0..=1.0).contains(&l.r) && (0.0..=1.0).contains(&l.t),
                        "{k} {s} {d}: {l:?}"
                    );
                    let l = layer(k as f32, s as f32, d as f32);
                    assert!(
                        (0.0..=1.0).contains(&l.r) && (0.0..=1.0).contains(&l.t),
                        "{k} {s} {d}: {l:?}"
                    );
                }
                let r = r_infinity(k, s);
                assert!((0.0..=1.0).contains(&r), "{k} {s}");
            }
        }
    }

    #[test]
    fn compose_guards_perfect_reflectors_and_products_near_one() {
        let mirror = Layer { r: 1.0, t: 0.0 };
        assert_eq!(compose(mirror, mirror), mirror);
        assert_eq!(compose(Layer { r: 1.0f32, t: 0.0 }, Layer { r: 1.0, t: 0.0 }).r, 1.0);
        assert_eq!(over_background(mirror, 1.0), 1.0);
        assert_eq!(over_background(Layer::<f32> { r: 1.0, t: 0.0 }, 1.0), 1.0);
        // Two non-absorbing layers with R = 1 - 1e-12 each (S d = 1e12 - 1): together S d = 2e12 - 2.
        let eps = 1e-12;
        let l = Layer { r: 1.0 - eps, t: eps };
        let c = compose(l, l);
        assert!(c.r.is_finite() && c.t.is_finite());
        assert!(close(c.r, 1.0 - 0.5 * eps, 1e-15), "{c:?}");
        assert!(close(c.t, 0.5 * eps, 1e-16), "{c:?}");
        let rb = over_background(l, 1.0 - eps);
        assert!(rb.is_finite() && rb <= 1.0 && rb > 1.0 - eps);
        // The empty layer is the identity.
        let x = layer(0.3, 0.7, 1.1);
        let a = compose(Layer::empty(), x);
        let b = compose(x, Layer::empty());
        assert!(close(a.r, x.r, 1e-15) && close(a.t, x.t, 1e-15));
        assert!(close(b.r, x.r, 1e-15) && close(b.t, x.t, 1e-15));
        // Over a black background only the layer's own reflectance remains; over white a lossless layer is white.
        assert!(close(over_background(x, 0.0), x.r, 1e-15));
        assert!(close(over_background(layer(0.0, 5.0, 0.3), 1.0), 1.0, 1e-14));
    }

    #[test]
    fn over_background_equals_composition_with_an_opaque_layer() {
        let top = layer(0.1, 0.9, 0.6);
        let bottom = Layer { r: 0.42, t: 0.0 };
        assert!(close(over_background(top, 0.42), compose(top, bottom).r, 1e-15));
    }

    /// Measures the f32 evaluation error against f64 at the same inputs (the notes claim 1.5e-7 against a
    /// 60-digit reference; f64 is ~1e-16 from such a reference, so it serves as one here).
    #[test]
    fn f32_matches_f64_reference() {
        let mut rng = XorShift(0x9e37_79b9_7f4a_7c15);
        let mut max_err = 0.0f64;
        for i in 0..20_000 {
            let mut k = rng.log_uniform(-6.0, 6.0);
            let mut s = rng.log_uniform(-6.0, 6.0);
            match i % 10 {
                0 => k = 0.0,
                1 => s = 0.0,
                _ => {}
            }
            let d = rng.log_uniform(-6.0, 3.0);
            let (k32, s32, d32) = (k as f32, s as f32, d as f32);
            let lo = layer(k32, s32, d32);
            let hi = layer(k32 as f64, s32 as f64, d32 as f64);
            assert!(lo.r.is_finite() && lo.t.is_finite());
            let err = (lo.r as f64 - hi.r).abs().max((lo.t as f64 - hi.t).abs());
            max_err = max_err.max(err);
        }
        println!("f32 vs f64 max abs error: {max_err:e}");
        // Measured 1.63e-7: 2.7 ulp of an R near 0.94 (K d tiny, S d ~ 16); the notes' 1.5e-7 was over 3000 cases.
        assert!(max_err < 2e-7, "{max_err:e}");
    }

    /// K and S from 0 to 1e6, log-uniform-ish, with exact zeros.
    fn coeff() -> impl Strategy<Value = f64> {
        prop_oneof![
            1 => Just(0.0),
            6 => (-9.0f64..6.0).prop_map(|e| 10f64.powf(e)),
            1 => Just(1e6),
        ]
    }

    fn thickness() -> impl Strategy<Value = f64> {
        (-6.0f64..3.0).prop_map(|e| 10f64.powf(e))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]

        #[test]
        fn layer_is_physical(k in coeff(), s in coeff(), d in thickness()) {
            for l in [layer(k, s, d), { let l = layer(k as f32, s as f32, d as f32); Layer { r: l.r as f64, t: l.t as f64 } }] {
                prop_assert!(l.r.is_finite() && l.t.is_finite());
                prop_assert!((0.0..=1.0).contains(&l.r) && (0.0..=1.0).contains(&l.t));
                prop_assert!(l.r + l.t <= 1.0 + 1e-6, "{:?}", l);
            }
            let l = layer(k, s, d);
            let sum = l.r + l.t;
            prop_assert!(sum <= 1.0 + 1e-15, "{l:?}");
            if k == 0.0 {
                prop_assert!((sum - 1.0).abs() <= 1e-6, "lossless layer loses light: {l:?}");
            } else if k * d >= 1e-3 {
                // Absorption is at least about min(K d, sqrt(2K/S)) >= 1.4e-6 over this range.
                prop_assert!(sum < 1.0 - 1e-7, "absorbing layer loses nothing: {l:?}");
            }
        }

        #[test]
        fn sublayers_compose_to_one_layer_f64(k in coeff(), s in coeff(), d in thickness(), n in 2usize..=16) {
            let one = layer(k, s, d);
            let part = layer(k, s, d / n as f64);
            let stack = (1..n).fold(part, |acc, _| compose(acc, part));
            prop_assert!((stack.r - one.r).abs() <= 1e-9, "{stack:?} vs {one:?}");
            prop_assert!((stack.t - one.t).abs() <= 1e-9, "{stack:?} vs {one:?}");
        }

        #[test]
        fn sublayers_compose_to_one_layer_f32(k in coeff(), s in coeff(), d in thickness(), n in 2usize..=16) {
            let (k, s, d) = (k as f32, s as f32, d as f32);
            let one = layer(k, s, d);
            let part = layer(k, s, d / n as f32);
            let stack = (1..n).fold(part, |acc, _| compose(acc, part));
            prop_assert!((stack.r - one.r).abs() <= 1e-4, "{stack:?} vs {one:?}");
            prop_assert!((stack.t - one.t).abs() <= 1e-4, "{stack:?} vs {one:?}");
        }

        #[test]
        fn r_infinity_is_the_thick_limit(k in coeff(), s in coeff()) {
            let r = r_infinity(k, s);
            prop_assert!((0.0..=1.0).contains(&r));
            // Thick enough: the transmitted part is negligible and R has converged.
            if k > 1e-3 || s == 0.0 {
                let l = layer(k, s, 1e5);
                prop_assert!((l.r - r).abs() <= 1e-9, "{l:?} vs {r}");
            }
        }
    }

    /// Reflectance of `layers` (front first) over a background, by the backward recursion over homogeneous layers:
    /// `R_i = r_i + t_i^2 R_(i+1) / (1 - r_i R_(i+1))`, exact because each single layer is symmetric.
    fn backward(layers: &[Layer<f64>], r_background: f64) -> f64 {
        layers
            .iter()
            .rev()
            .fold(r_background, |below, l| l.r + l.t * l.t * below / (1.0 - l.r * below))
    }

    /// The stack's T and back reflectance by the same recursion from the front (the stack lit from behind).
    fn forward_exact(layers: &[Layer<f64>]) -> Stack<f64> {
        layers
            .iter()
            .fold(Stack::empty(), |acc, &l| acc.then(Stack::of(l), KmComposition::Exact))
    }

    #[test]
    fn two_sided_stacks_match_closed_forms() {
        // A non-scattering absorber a few cm thick in front of a weak white scatterer, and the other way round.
        let absorber = layer(0.05, 0.0, 20.0);
        let scatterer = layer(0.001, 0.05, 20.0);
        let third = layer(0.3, 2.0, 0.7);
        for r_g in [0.0, 1.0, 0.35] {
            for layers in [
                vec![absorber, scatterer],
                vec![scatterer, absorber],
                vec![absorber, scatterer, third],
                vec![third, absorber, scatterer],
            ] {
                let stack = forward_exact(&layers);
                let want = backward(&layers, r_g);
                let got = stack.over_background(r_g, KmComposition::Exact);
                assert!(close(got, want, 1e-13), "{layers:?} over {r_g}: {got} vs {want}");
                // Seen from behind, the stack is the reversed one.
                let reversed: Vec<_> = layers.iter().rev().copied().collect();
                assert!(close(stack.r_back, backward(&reversed, 0.0), 1e-13));
                assert!(close(stack.r_front, backward(&layers, 0.0), 1e-13));
                assert!(close(
                    stack.flipped().over_background(r_g, KmComposition::Exact),
                    backward(&reversed, r_g),
                    1e-13
                ));
            }
        }
        // Absorber over scatterer over white, spelled out: R = Ta^2 Rsg (Ra = 0), Rsg = Rs + Ts^2 / (1 - Rs).
        let rsg = scatterer.r + scatterer.t * scatterer.t / (1.0 - scatterer.r);
        let want = absorber.t * absorber.t * rsg;
        let got = forward_exact(&[absorber, scatterer]).over_background(1.0, KmComposition::Exact);
        assert!(close(got, want, 1e-13), "{got} vs {want}");
        // The paper's eq. (1) is off here (docs/numerics.md gives the colour difference) ...
        let paper = Stack::of(absorber)
            .then(Stack::of(scatterer), KmComposition::Paper)
            .over_background(1.0, KmComposition::Paper);
        assert!((paper - want).abs() > 1e-3, "{paper} vs {want}");
        // ... and exact for identical layers.
        let same = layer(0.2, 1.3, 0.4);
        let p = (0..5).fold(Stack::empty(), |acc, _| acc.then(Stack::of(same), KmComposition::Paper));
        assert!(close(
            p.over_background(0.6, KmComposition::Paper),
            backward(&[same; 5], 0.6),
            1e-13
        ));
    }

    #[test]
    fn stacks_guard_perfect_reflectors_and_bound_what_lies_behind() {
        let mirror = Stack::of(Layer { r: 1.0, t: 0.0 });
        for c in [KmComposition::Exact, KmComposition::Paper] {
            assert_eq!(mirror.then(mirror, c).r_front, 1.0);
            assert_eq!(mirror.over_background(1.0f64, c), 1.0);
            let near = Stack::of(Layer {
                r: 1.0f32 - 1e-7,
                t: 1e-7,
            });
            let s = near.then(near, c);
            assert!(s.r_front.is_finite() && s.t.is_finite() && s.r_back.is_finite());
        }
        assert_eq!(Stack::<f64>::empty().remaining_influence(), 1.0);
        assert_eq!(mirror.remaining_influence(), 0.0);
        // T = 1e-2 behind a stack that reflects 0.99 back: what lies deeper can still change R by up to 1e-2.
        let s = Stack {
            r_front: 0.2,
            r_back: 0.99,
            t: 1e-2,
        };
        assert!(close(s.remaining_influence(), 1e-2, 1e-12));
        let worst = s.over_background(1.0, KmComposition::Exact) - s.over_background(0.0, KmComposition::Exact);
        assert!(worst <= s.remaining_influence() + 1e-12 && worst > 0.5 * s.remaining_influence());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(500))]

        /// Stacks of different layers composed front to back, grouped any way, equal the backward recursion.
        #[test]
        fn exact_stacks_equal_the_backward_recursion(
            ks in prop::collection::vec((coeff(), coeff(), thickness()), 1..6),
            r_g in 0.0f64..=1.0,
            split in 0usize..6,
        ) {
            let layers: Vec<_> = ks.iter().map(|&(k, s, d)| layer(k, s, d)).collect();
            let want = backward(&layers, r_g);
            let split = split.min(layers.len());
            let (a, b) = layers.split_at(split);
            let grouped = forward_exact(a).then(forward_exact(b), KmComposition::Exact);
            let got = grouped.over_background(r_g, KmComposition::Exact);
            prop_assert!((got - want).abs() <= 1e-9, "{got} vs {want}");
        }

        /// Sub-layers of two materials, composed at any step, equal the closed form of the two thick layers.
        #[test]
        fn mixed_sublayers_at_any_step_equal_the_closed_form(
            (ka, sa, da) in (coeff(), coeff(), thickness()),
            (kb, sb, db) in (coeff(), coeff(), thickness()),
            na in 1usize..=12,
            nb in 1usize..=12,
            r_g in 0.0f64..=1.0,
        ) {
            let want = backward(&[layer(ka, sa, da), layer(kb, sb, db)], r_g);
            let sub = |k: f64, s: f64, d: f64, n: usize| vec![layer(k, s, d / n as f64); n];
            let mut layers = sub(ka, sa, da, na);
            layers.extend(sub(kb, sb, db, nb));
            let got = forward_exact(&layers).over_background(r_g, KmComposition::Exact);
            prop_assert!((got - want).abs() <= 1e-9, "{got} vs {want}");
            // In f32 too, as the renderers compute.
            let got32 = layers
                .iter()
                .fold(Stack::<f32>::empty(), |acc, l| {
                    acc.then(Stack::of(Layer { r: l.r as f32, t: l.t as f32 }), KmComposition::Exact)
                })
                .over_background(r_g as f32, KmComposition::Exact);
            prop_assert!((got32 as f64 - want).abs() <= 2e-4, "{got32} vs {want}");
        }
    }
}
