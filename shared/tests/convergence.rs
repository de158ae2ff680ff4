//! The CPU reference is the ground truth of the project, so its images must converge as the step shrinks: the
//! CIEDE2000 difference to a render at a fine step falls with the step, and is small at the default step.

use spectravol_shared::metric::diff_images;
use spectravol_shared::render::fixtures::Fixture;
use spectravol_shared::render::{render, RenderMode};

fn errors(fixture: Fixture, mode: RenderMode, steps: &[f32], fine_step: f32) -> Vec<f64> {
    let frame = |step: f32| render(&fixture.scene(mode, 40, 48, step, 8).expect("fixture scene"));
    let fine = frame(fine_step);
    steps
        .iter()
        .map(|&s| diff_images(&frame(s).srgb8, &fine.srgb8).expect("same size").mean)
        .collect()
}

/// Errors must fall with the step (allowing 8-bit noise), at least halve from step 2 to step 0.25, and end below
/// `final_bound`. Thin or sharp features (the head's one-voxel skull, a glass surface seen through refraction) are
/// sampled, not pre-integrated, in the Kubelka-Munk modes, so they converge more slowly than the RGBA mode.
fn assert_converges(fixture: Fixture, mode: RenderMode, final_bound: f64) {
    let steps = [2.0, 1.0, 0.5, 0.25];
    let e = errors(fixture, mode, &steps, 0.0625);
    println!("{fixture:?} {mode:?}: mean CIEDE2000 vs step 0.0625 at steps {steps:?}: {e:?}");
    for w in e.windows(2) {
        // Allow a little noise (8-bit quantisation) but require a downward trend.
        assert!(
            w[1] <= w[0] * 1.05 + 0.02,
            "{fixture:?} {mode:?} does not converge: {e:?}"
        );
    }
    assert!(
        e[3] < 0.5 * e[0],
        "{fixture:?} {mode:?}: error does not halve from step 2 to 0.25: {e:?}"
    );
    assert!(
        e[3] < final_bound,
        "{fixture:?} {mode:?}: step 0.25 is too far from the fine render: {e:?}"
    );
}

#[test]
fn rgba_converges() {
    assert_converges(Fixture::Head, RenderMode::Rgba, 0.5);
    assert_converges(Fixture::BlueCube, RenderMode::Rgba, 0.5);
}

#[test]
fn spectral_converges() {
    assert_converges(Fixture::BlueCube, RenderMode::Spectral, 0.5);
    assert_converges(Fixture::Head, RenderMode::Spectral, 2.0);
}

#[test]
fn refractive_converges() {
    assert_converges(Fixture::GlassSphere, RenderMode::SpectralRefractive, 3.0);
}

/// Pre-integrated Kubelka-Munk segments integrate thin shells of material (in value) that point samples hit or
/// miss, which draws rings and speckle: on the refractive cube's walls (materials 0.008 wide in value), against a
/// fine point-sampled reference, their error at the usual steps 0.5 and 1 is at most half the point samples'.
#[test]
fn preintegrated_segments_at_least_halve_the_spectral_error() {
    use spectravol_shared::presets::Builtin;
    use spectravol_shared::render::background::BackgroundImage;
    use spectravol_shared::render::{Classification, KmSampling, SceneBuilder};
    use spectravol_shared::spectrum::WavelengthGrid;
    use std::sync::Arc;
    let preset = Builtin::RefractiveCube;
    let volume = Arc::new(preset.generate_small(64).expect("small refractive cube"));
    let grid = Arc::new(WavelengthGrid::visible(8).unwrap());
    let classification = Classification::Spectral {
        map: preset.material_map(&volume, &grid, false).unwrap(),
        grid,
    };
    let frame = |step: f32, sampling: KmSampling| {
        let mut b = SceneBuilder::new(volume.clone(), preset.camera(&volume), 48, 48);
        b.background = Arc::new(BackgroundImage::from_pattern(preset.background()));
        b.step = step;
        b.km_sampling = sampling;
        // Matte light: the claim is about sampling the materials; a highlight follows the gradients, which both
        // samplings read at the same points, and at step 1 it adds the same error to both.
        b.shading = Some(spectravol_shared::render::shading::Shading {
            ambient: 0.3,
            diffuse: 0.7,
            specular: 0.0,
            ..Default::default()
        });
        render(&b.build(&classification).expect("refractive cube scene"))
    };
    let fine = frame(1.0 / 32.0, KmSampling::Point);
    for step in [0.5, 1.0] {
        let point = diff_images(&frame(step, KmSampling::Point).srgb8, &fine.srgb8).unwrap();
        let pre = diff_images(&frame(step, KmSampling::Preintegrated).srgb8, &fine.srgb8).unwrap();
        println!("refractive cube, spectral, step {step}: point {point:?}, pre-integrated {pre:?}");
        assert!(pre.mean * 2.0 <= point.mean, "step {step}: {pre:?} vs {point:?}");
        assert!(pre.p99 * 2.0 <= point.p99, "step {step}: {pre:?} vs {point:?}");
    }
}
