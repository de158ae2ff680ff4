//! One small image per mode, compared by CIEDE2000 with a committed reference under the central tolerance
//! (`metric::TOLERANCE`). A missing reference fails; `SPECTRAVOL_BLESS=1` writes it on purpose.

use std::path::PathBuf;

use spectravol_shared::metric::assert_matches_reference;
use spectravol_shared::render::fixtures::Fixture;
use spectravol_shared::render::surface::RenderStyle;
use spectravol_shared::render::{render, RenderMode};

fn reference(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/reference")
        .join(format!("{name}.png"))
}

fn check(fixture: Fixture, mode: RenderMode, name: &str) {
    let scene = fixture.scene(mode, 48, 64, 0.5, 31).expect("fixture scene");
    let frame = render(&scene);
    assert_matches_reference(&reference(name), &frame.srgb8);
}

#[test]
fn rgba_head() {
    check(Fixture::Head, RenderMode::Rgba, "rgba-head");
}

#[test]
fn spectral_blue_cube() {
    check(Fixture::BlueCube, RenderMode::Spectral, "spectral-blue-cube");
}

#[test]
fn refractive_glass_sphere() {
    check(
        Fixture::GlassSphere,
        RenderMode::SpectralRefractive,
        "refractive-glass-sphere",
    );
}

/// The head in a surface style (the paper's Fig. 1 b-d), with shadows from a light above and left of the viewer.
fn check_styled(mode: RenderMode, style: RenderStyle, shadows: bool, name: &str) {
    check_fixture_styled(Fixture::Head, mode, style, shadows, name);
}

fn check_fixture_styled(fixture: Fixture, mode: RenderMode, style: RenderStyle, shadows: bool, name: &str) {
    let mut b = fixture.styled_builder(48, 64, style, shadows);
    b.step = 0.5;
    let classification = fixture.classification(mode, &b.volume, 31);
    let frame = render(&b.build(&classification).expect("styled fixture scene"));
    assert_matches_reference(&reference(name), &frame.srgb8);
}

#[test]
fn rgba_head_isosurfaces_with_shadows() {
    check_styled(
        RenderMode::Rgba,
        RenderStyle::Isosurface,
        true,
        "rgba-head-isosurface-shadows",
    );
}

#[test]
fn spectral_head_mixed() {
    check_styled(RenderMode::Spectral, RenderStyle::Mixed, false, "spectral-head-mixed");
}

#[test]
fn spectral_head_isosurfaces_with_shadows() {
    check_styled(
        RenderMode::Spectral,
        RenderStyle::Isosurface,
        true,
        "spectral-head-isosurface-shadows",
    );
}

/// Surfaces along bent paths: the SF11 sphere's surface, crossed again on the refracted and dispersed way out, in
/// the mixed style with shadows.
#[test]
fn refractive_glass_sphere_mixed_with_shadows() {
    check_fixture_styled(
        Fixture::GlassSphere,
        RenderMode::SpectralRefractive,
        RenderStyle::Mixed,
        true,
        "refractive-glass-sphere-mixed-shadows",
    );
}
