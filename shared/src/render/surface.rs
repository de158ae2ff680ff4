//! Isosurfaces (the paper's Fig. 1 b-d): render styles, the surfaces a scene holds, where a ray first crosses one,
//! and shadow rays toward the light.
//!
//! **Crossings.** A ray marches the same segments as the volume style (`render` module's sampling convention). A
//! segment whose end values lie on different sides of an iso value `v` (or whose back end is exactly `v`) holds a
//! crossing; it is refined by [`BISECTION_STEPS`] bisections of the trilinear field and a final secant step in the
//! last bracket, so the surface's position does not depend on the step (to about `step / 2^BISECTION_STEPS`). The
//! earliest crossing of any of the scene's iso values wins; after a surface that lets light through, the march goes
//! on from the crossing, where the field equals that surface's value exactly (so it is not found again there).
//!
//! **Styles.** `isosurface` composites only the surfaces (each with its colour and opacity, or its material's
//! reflectance in the KM modes); `mixed` composites the volume up to each surface (the piece of the segment before
//! the crossing, with its true length), then the surface, then the rest of the segment. Empty-space skipping stays
//! exact: a brick is skipped only when no iso value lies in its value range (and, in `mixed`, the transfer function
//! or material map is clear there too), and the field is continuous, so no crossing lies inside it.
//!
//! **Shadows.** From a surface point, a shadow ray toward the light starts [`SHADOW_OFFSET_VOXELS`] voxels off the
//! surface (so the surface does not shadow itself where it was found) and marches segments of
//! [`SHADOW_STEP_FACTOR`] view steps to the volume's face, skipping empty bricks. It multiplies the light that gets through by `1 - opacity` of every
//! surface it crosses and, in `mixed`, by the volume's transmittance: `1 - alpha` per pre-integrated RGBA segment,
//! the layer's `T` per band in the KM modes (light crosses it once on its way in). It stops once less than
//! [`SHADOW_OPAQUE`] gets through in every channel.

use glam::Vec3;

use super::field::Field;
use super::scene::Scene;
use super::segments::Segments;
use crate::camera::Ray;
use crate::color::Rgb;
use crate::volume::intersect_box;

/// Most isosurfaces of one scene.
pub const MAX_ISOSURFACES: usize = 4;
/// Bisections of a crossing's segment before the final secant step.
pub const BISECTION_STEPS: u32 = 8;
/// `mixed`, KM modes: a piece of a segment cut by a crossing is this many sub-layers of values interpolated
/// linearly between its ends (the model pre-integrated segments assume), each of its own K and S; one layer of the
/// midpoint value would turn a piece that spans a thin shell of material into a slab of it.
pub const PIECE_SUBLAYERS: u32 = 4;
/// Most surfaces one ray composites (after that it goes on through the volume only, or stops in `isosurface`).
pub const MAX_SURFACE_HITS: u32 = 8;
/// Where a shadow ray starts: this many voxels (of the smallest spacing) from the surface toward the light.
pub const SHADOW_OFFSET_VOXELS: f32 = 1.0;
/// A shadow ray stops once at most this fraction of the light gets through in every channel.
pub const SHADOW_OPAQUE: f32 = 1e-3;
/// Shadow rays march segments of this many view steps: shadows are soft in what they show, and each surface a ray
/// composites casts one, so their samples are what the surface styles' shadows cost.
pub const SHADOW_STEP_FACTOR: f32 = 2.0;

/// What a render shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RenderStyle {
    /// Direct volume rendering through the transfer function or material map.
    #[default]
    Volume,
    /// The isosurfaces alone.
    Isosurface,
    /// The volume up to each isosurface, then the surface.
    Mixed,
}

impl RenderStyle {
    pub fn has_surfaces(self) -> bool {
        self != RenderStyle::Volume
    }
    pub fn has_volume(self) -> bool {
        self != RenderStyle::Isosurface
    }
}

/// One isosurface as a scene is built from it.
#[derive(Debug, Clone, PartialEq)]
pub struct Isosurface {
    /// Iso value in data units (e.g. Hounsfield units).
    pub value: f64,
    /// Linear sRGB in [0, 1] (RGBA mode, and the KM modes' reflectance when no `reflectance` is given).
    pub colour: Rgb,
    /// In [0, 1]: 1 is opaque.
    pub opacity: f32,
    /// KM modes: the surface reflects this material's `R_inf` (an infinitely thick layer of it); `None`: the
    /// colour's reflectance spectrum.
    pub material: Option<crate::material::Material>,
}

impl Isosurface {
    /// An opaque-or-not surface of one colour at `value` (data units), with no material.
    pub fn coloured(value: f64, rgb: [f64; 3], opacity: f32) -> Self {
        Self {
            value,
            colour: Rgb::from_array(rgb),
            opacity,
            material: None,
        }
    }
}

/// The surfaces of a scene, baked: iso values normalised like the volume, colours, opacities and reflectances.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Surfaces {
    /// Normalised iso values.
    pub values: Vec<f32>,
    pub opacity: Vec<f32>,
    /// Linear sRGB per surface (RGBA mode).
    pub colour: Vec<[f32; 3]>,
    /// Reflectance per surface and band (KM modes; empty in RGBA mode).
    pub reflectance: Vec<Vec<f32>>,
}

impl Surfaces {
    pub fn len(&self) -> usize {
        self.values.len()
    }
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// Whether any iso value lies in `[lo, hi]` (normalised): a brick with that value range may hold a crossing.
    pub fn any_in(&self, lo: f32, hi: f32) -> bool {
        self.values.iter().any(|&v| lo <= v && v <= hi)
    }
}

/// Whether a segment from value `f_lo` to `f_hi` (each minus the iso value) crosses the surface: its ends lie on
/// different sides, or its back end lies on it (and its front does not).
#[inline(always)]
pub fn crosses(f_lo: f32, f_hi: f32) -> bool {
    f_lo != 0.0 && (f_hi == 0.0 || (f_lo > 0.0) != (f_hi > 0.0))
}

/// The crossing of iso value `v` between `t_lo` and `t_hi` (where the field minus `v` is `f_lo` and `f_hi`, on
/// different sides): [`BISECTION_STEPS`] bisections, then the secant in the last bracket.
#[inline]
pub(crate) fn refine(field: &impl Field, a: Vec3, b: Vec3, v: f32, t: [f32; 2], f: [f32; 2]) -> f32 {
    let ([mut lo, mut hi], [mut f_lo, mut f_hi]) = (t, f);
    for _ in 0..BISECTION_STEPS {
        let mid = 0.5 * (lo + hi);
        let f_mid = field.value(a + b * mid) - v;
        if f_mid == 0.0 {
            return mid;
        }
        if (f_mid > 0.0) == (f_lo > 0.0) {
            lo = mid;
            f_lo = f_mid;
        } else {
            hi = mid;
            f_hi = f_mid;
        }
    }
    let den = f_lo - f_hi;
    if den != 0.0 {
        lo + (hi - lo) * (f_lo / den).clamp(0.0, 1.0)
    } else {
        0.5 * (lo + hi)
    }
}

/// The earliest crossing of any of `values` between `t_lo` (field value `s_lo`) and `t_hi` (`s_hi`): its ray
/// parameter and the surface's index.
#[inline]
pub(crate) fn first_crossing(
    field: &impl Field,
    a: Vec3,
    b: Vec3,
    values: &[f32],
    (t_lo, s_lo): (f32, f32),
    (t_hi, s_hi): (f32, f32),
) -> Option<(f32, usize)> {
    let mut best: Option<(f32, usize)> = None;
    for (k, &v) in values.iter().enumerate() {
        let (f_lo, f_hi) = (s_lo - v, s_hi - v);
        if !crosses(f_lo, f_hi) {
            continue;
        }
        let t = refine(field, a, b, v, [t_lo, t_hi], [f_lo, f_hi]);
        if best.is_none_or(|(tb, _)| t < tb) {
            best = Some((t, k));
        }
    }
    best
}

/// What attenuates a shadow ray: the volume (in `mixed`) and the surfaces it crosses.
pub(crate) trait Occlusion {
    /// Attenuates by the volume's segment from value `s_front` to `s_back`, `fraction` of a step long.
    fn volume(&mut self, s_front: f32, s_back: f32, fraction: f32);
    /// Attenuates by a surface of opacity `opacity`.
    fn surface(&mut self, opacity: f32);
    /// Whether less than [`SHADOW_OPAQUE`] gets through in every channel.
    fn is_dark(&self) -> bool;
}

/// Marches a shadow ray from the world point `from` toward the light along unit `light`, feeding what it meets to
/// `occlusion` (see the module documentation).
pub(crate) fn march_shadow(
    scene: &Scene,
    field: &impl Field,
    surfaces: &Surfaces,
    with_volume: bool,
    from: Vec3,
    light: Vec3,
    occlusion: &mut impl Occlusion,
) {
    let volume = &scene.volume;
    let ray = Ray {
        origin: from + light * (SHADOW_OFFSET_VOXELS * volume.min_spacing()),
        dir: light,
    };
    let Some((t0, t1)) = intersect_box(&ray, volume.bounds()) else {
        return;
    };
    let a = volume.world_to_texture(ray.origin);
    let b = volume.world_to_texture(ray.origin + ray.dir) - a;
    for seg in Segments::new(scene, *field, (a, b), (t0, t1), scene.step_mm * SHADOW_STEP_FACTOR) {
        let (s_front, s_back) = (seg.s_front, seg.s_back);
        if with_volume {
            // The tables are of the view step: a shadow segment is that many of them.
            occlusion.volume(s_front, s_back, seg.len / scene.step_mm);
        }
        for (&v, &opacity) in surfaces.values.iter().zip(&surfaces.opacity) {
            if crosses(s_front - v, s_back - v) {
                occlusion.surface(opacity);
            }
        }
        if occlusion.is_dark() {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A field linear along x: value = x (texture coordinate).
    #[derive(Clone, Copy)]
    struct Ramp;
    impl Field for Ramp {
        type Cache = ();
        fn value(&self, p: Vec3) -> f32 {
            p.x
        }
        fn gradient(&self, _: Vec3) -> Vec3 {
            Vec3::X
        }
    }

    /// A field quadratic along x: value = x^2.
    #[derive(Clone, Copy)]
    struct Parabola;
    impl Field for Parabola {
        type Cache = ();
        fn value(&self, p: Vec3) -> f32 {
            p.x * p.x
        }
        fn gradient(&self, p: Vec3) -> Vec3 {
            Vec3::X * 2.0 * p.x
        }
    }

    #[test]
    fn crossings_need_a_change_of_side_or_a_landing() {
        assert!(crosses(-1.0, 1.0));
        assert!(crosses(1.0, -1.0));
        assert!(crosses(1.0, 0.0));
        assert!(crosses(-1.0, 0.0));
        assert!(!crosses(0.0, 1.0), "starting on the surface is no new crossing");
        assert!(!crosses(1.0, 2.0));
        assert!(!crosses(-1.0, -2.0));
        // Tiny values whose product underflows still count.
        assert!(crosses(-1e-30, 1e-30));
    }

    #[test]
    fn a_linear_field_is_crossed_exactly() {
        let (a, b) = (Vec3::ZERO, Vec3::X);
        for v in [0.1f32, 0.37, 0.5, 0.99] {
            let hit = first_crossing(&Ramp, a, b, &[v], (0.0, 0.0), (1.0, 1.0)).unwrap();
            assert!((hit.0 - v).abs() < 1e-6, "{v}: {hit:?}");
        }
    }

    #[test]
    fn the_crossing_does_not_depend_on_the_step() {
        // x^2 = 0.3 at x = sqrt(0.3); segments of very different lengths around it find the same point.
        let (a, b) = (Vec3::ZERO, Vec3::X);
        let exact = 0.3f32.sqrt();
        for (lo, hi) in [(0.5, 0.6), (0.0, 1.0), (0.3, 0.9), (0.54, 0.55)] {
            let (t, _) = first_crossing(&Parabola, a, b, &[0.3], (lo, lo * lo), (hi, hi * hi)).unwrap();
            assert!((t - exact).abs() < 1e-5, "[{lo}, {hi}]: {t} vs {exact}");
        }
    }

    #[test]
    fn the_earliest_of_several_surfaces_wins() {
        let (a, b) = (Vec3::ZERO, Vec3::X);
        let hit = first_crossing(&Ramp, a, b, &[0.8, 0.2, 0.5], (0.0, 0.0), (1.0, 1.0)).unwrap();
        assert_eq!(hit.1, 1);
        assert!((hit.0 - 0.2).abs() < 1e-6);
        // Marching down the ramp, the highest value comes first.
        let down = first_crossing(&Ramp, Vec3::X, -Vec3::X, &[0.8, 0.2, 0.5], (0.0, 1.0), (1.0, 0.0)).unwrap();
        assert_eq!(down.1, 0);
        assert!((down.0 - 0.2).abs() < 1e-6);
        // Out of range, nothing.
        assert!(first_crossing(&Ramp, a, b, &[1.5, -0.5], (0.0, 0.0), (1.0, 1.0)).is_none());
    }

    #[test]
    fn bricks_hold_a_surface_when_its_value_is_in_their_range() {
        let s = Surfaces {
            values: vec![0.25, 0.75],
            ..Surfaces::default()
        };
        assert!(s.any_in(0.2, 0.3));
        assert!(s.any_in(0.75, 0.8));
        assert!(!s.any_in(0.3, 0.7));
        assert!(!s.any_in(0.8, 1.0));
    }
}
