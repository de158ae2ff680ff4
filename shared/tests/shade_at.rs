//! `ShadeAt`: lighting volume segments at their sample points instead of their midpoints is a speed choice whose
//! error is bounded and vanishes with the step, never a silent change of the reference.

use std::sync::Arc;

use spectravol_shared::metric::{diff_images, TOLERANCE};
use spectravol_shared::render::fixtures::Fixture;
use spectravol_shared::render::scene::{Gradients, KmSampling, RenderMode, SceneBuilder, SceneError};
use spectravol_shared::render::shading::{ShadeAt, Shading, ShadingError};
use spectravol_shared::render::surface::RenderStyle;
use spectravol_shared::render::{render, Frame};
use spectravol_shared::volume::gradient::GradientVolume;

fn frame(fixture: Fixture, mode: RenderMode, mut b: SceneBuilder, at: ShadeAt) -> Frame {
    b.shading = Some(Shading {
        at,
        ..Shading::default()
    });
    let c = fixture.classification(mode, &b.volume, 8);
    render(&b.build(&c).expect("fixture scene"))
}

/// Mean absolute difference of the linear pixels, per channel.
fn mean_abs(a: &Frame, b: &Frame) -> f64 {
    let sum: f64 = a
        .linear
        .iter()
        .zip(&b.linear)
        .map(|(p, q)| (p.r - q.r).abs() + (p.g - q.g).abs() + (p.b - q.b).abs())
        .sum();
    sum / (3 * a.linear.len()) as f64
}

fn packed(mut b: SceneBuilder) -> SceneBuilder {
    b.gradients = Gradients::CentralPacked(Arc::new(GradientVolume::central_differences(&b.volume)));
    b
}

#[test]
fn sample_points_change_the_light_within_the_image_tolerance_of_the_midpoints() {
    for fixture in [Fixture::Head, Fixture::GlassSphere] {
        for (mode, sampling, style) in [
            (RenderMode::Rgba, KmSampling::Preintegrated, RenderStyle::Volume),
            (RenderMode::Rgba, KmSampling::Preintegrated, RenderStyle::Mixed),
            (RenderMode::Spectral, KmSampling::Preintegrated, RenderStyle::Volume),
            (RenderMode::Spectral, KmSampling::Preintegrated, RenderStyle::Mixed),
        ] {
            let mut b = packed(fixture.styled_builder(32, 40, style, false));
            b.km_sampling = sampling;
            let midpoint = frame(fixture, mode, b.clone(), ShadeAt::SegmentMidpoint);
            let samples = frame(fixture, mode, b, ShadeAt::SamplePoints);
            let case = format!("{fixture:?} {mode:?} {style:?}");
            // The choice is taken (the light moves), and what it costs stays within the project's one tolerance.
            assert!(mean_abs(&midpoint, &samples) > 0.0, "{case}: no pixel changed");
            let diff = diff_images(&midpoint.srgb8, &samples.srgb8).unwrap();
            TOLERANCE.check(&diff).unwrap_or_else(|e| panic!("{case}: {e}"));
            assert!(samples
                .linear
                .iter()
                .all(|p| p.to_array().iter().all(|c| c.is_finite())));
        }
    }
}

#[test]
fn the_error_of_sample_points_shrinks_with_the_step() {
    // Lit half a step off the midpoint: the difference falls about linearly with the step.
    for (fixture, mode) in [(Fixture::Head, RenderMode::Rgba), (Fixture::Head, RenderMode::Spectral)] {
        let error = |step: f32| {
            let mut b = packed(fixture.builder(32, 40));
            b.step = step;
            let midpoint = frame(fixture, mode, b.clone(), ShadeAt::SegmentMidpoint);
            mean_abs(&midpoint, &frame(fixture, mode, b, ShadeAt::SamplePoints))
        };
        let (coarse, fine) = (error(1.0), error(0.25));
        assert!(coarse > 0.0, "{fixture:?} {mode:?}: no change at step 1");
        assert!(
            fine < 0.5 * coarse,
            "{fixture:?} {mode:?}: error {fine} at step 0.25 against {coarse} at step 1"
        );
    }
}

#[test]
fn point_samples_are_lit_where_they_are_sampled_either_way() {
    // A point-sampled segment samples its midpoint: there both choices are one, bit for bit.
    // (The mixed style's pieces cut by a surface are integrated between their ends, so there they differ.)
    for fixture in [Fixture::Head, Fixture::BlueCube] {
        let mut b = packed(fixture.builder(24, 24));
        b.km_sampling = KmSampling::Point;
        // A step that leaves a partial last segment on most rays.
        b.step = 0.7;
        let midpoint = frame(fixture, RenderMode::Spectral, b.clone(), ShadeAt::SegmentMidpoint);
        let samples = frame(fixture, RenderMode::Spectral, b, ShadeAt::SamplePoints);
        assert_eq!(midpoint.bit_digest(), samples.bit_digest(), "{fixture:?}");
    }
}

#[test]
fn refracted_paths_refuse_sample_points() {
    let fixture = Fixture::GlassSphere;
    let mut b = fixture.builder(16, 8);
    b.shading = Some(Shading {
        at: ShadeAt::SamplePoints,
        ..Shading::default()
    });
    let c = fixture.classification(RenderMode::SpectralRefractive, &b.volume, 4);
    assert!(matches!(
        b.build(&c),
        Err(SceneError::Shading(ShadingError::ShadeAtRefracted))
    ));
}
