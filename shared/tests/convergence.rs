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
