use super::*;
use std::mem::{offset_of, size_of};

fn parse(v: &ShaderVariant) -> naga::Module {
    let src = shader_source(v);
    match naga::front::wgsl::parse_str(&src) {
        Ok(m) => m,
        Err(e) => panic!("{}: {}", v.label(), e.emit_to_string(&src)),
    }
}

#[test]
fn every_variant_parses_and_validates() {
    let all = ShaderVariant::all();
    // RGBA: 2 unshaded + 6 shaded; per band count: KM 8, refractive 12, dispersive 12.
    assert_eq!(all.len(), 8 + 4 * 32, "{} variants", all.len());
    for v in &all {
        let module = parse(v);
        let src = shader_source(v);
        // All capabilities, and the minimal set the renderer requires (f16 packing, downlevel SHADER_F16_IN_F32).
        for caps in [naga::valid::Capabilities::all(), REQUIRED_CAPABILITIES] {
            let mut validator = naga::valid::Validator::new(naga::valid::ValidationFlags::all(), caps);
            if let Err(e) = validator.validate(&module) {
                panic!("{} ({caps:?}): {}", v.label(), e.emit_to_string(&src));
            }
        }
    }
}

#[test]
fn variants_contain_only_their_code() {
    for v in ShaderVariant::all() {
        let src = shader_source(&v);
        assert_eq!(src.contains("fn bend("), v.mode.refracts(), "{}", v.label());
        assert_eq!(src.contains("fn shading_factor("), v.shading, "{}", v.label());
        assert_eq!(src.contains("empty_bricks"), v.empty_space_skipping, "{}", v.label());
        let dispersive = matches!(v.mode, ShaderMode::KmDispersive { .. });
        assert_eq!(src.contains("fn shares_samples("), dispersive, "{}", v.label());
        assert_eq!(src.contains("grad_tex"), v.uses_gradient_texture(), "{}", v.label());
        assert_eq!(src.contains("fn gradient("), v.needs_gradient(), "{}", v.label());
        assert!(!src.contains("//#"), "{}: unprocessed directive", v.label());
    }
}

#[test]
fn frame_params_layout_matches_wgsl() {
    let module = parse(&ShaderVariant::new(
        ShaderMode::Km { bands: 31 },
        true,
        GradientMode::Precomputed,
        true,
    ));
    let (members, span) = module
        .types
        .iter()
        .find_map(|(_, ty)| match (&ty.name, &ty.inner) {
            (Some(name), naga::TypeInner::Struct { members, span }) if name == "Params" => {
                Some((members.clone(), *span))
            }
            _ => None,
        })
        .expect("struct Params in the shader");
    let rust: &[(&str, usize)] = &[
        ("eye", offset_of!(FrameParams, eye)),
        ("ortho", offset_of!(FrameParams, ortho)),
        ("forward", offset_of!(FrameParams, forward)),
        ("step_mm", offset_of!(FrameParams, step_mm)),
        ("right", offset_of!(FrameParams, right)),
        ("max_steps", offset_of!(FrameParams, max_steps)),
        ("up", offset_of!(FrameParams, up)),
        ("width", offset_of!(FrameParams, width)),
        ("extent", offset_of!(FrameParams, extent)),
        ("height", offset_of!(FrameParams, height)),
        ("spacing", offset_of!(FrameParams, spacing)),
        ("entries", offset_of!(FrameParams, entries)),
        ("bg_eye", offset_of!(FrameParams, bg_eye)),
        ("bg_distance", offset_of!(FrameParams, bg_distance)),
        ("bg_forward", offset_of!(FrameParams, bg_forward)),
        ("bg_width", offset_of!(FrameParams, bg_width)),
        ("bg_right_half", offset_of!(FrameParams, bg_right_half)),
        ("bg_height", offset_of!(FrameParams, bg_height)),
        ("bg_up_half", offset_of!(FrameParams, bg_up_half)),
        ("max_reflections", offset_of!(FrameParams, max_reflections)),
        ("dims", offset_of!(FrameParams, dims)),
        ("brick_size", offset_of!(FrameParams, brick_size)),
        ("bricks", offset_of!(FrameParams, bricks)),
        ("share_radius_mm", offset_of!(FrameParams, share_radius_mm)),
        ("ambient", offset_of!(FrameParams, ambient)),
        ("diffuse", offset_of!(FrameParams, diffuse)),
        ("min_spacing", offset_of!(FrameParams, min_spacing)),
        ("surface_gradient", offset_of!(FrameParams, surface_gradient)),
        ("opaque_alpha", offset_of!(FrameParams, opaque_alpha)),
        ("min_transmittance", offset_of!(FrameParams, min_transmittance)),
        ("_pad1", offset_of!(FrameParams, _pad1)),
    ];
    assert_eq!(members.len(), rust.len());
    for (m, (name, off)) in members.iter().zip(rust) {
        assert_eq!(m.name.as_deref(), Some(*name));
        assert_eq!(m.offset as usize, *off, "offset of {name}");
    }
    assert_eq!(span as usize, size_of::<FrameParams>());
}

#[test]
fn preprocessor_handles_else_and_nesting() {
    let src = "a\n//#if X\nb\n//#if Y\nc\n//#else\nd\n//#endif\n//#else\ne\n//#endif\nf\n";
    let mut out = String::new();
    preprocess(src, &["X"], &mut out);
    assert_eq!(out, "a\nb\nd\nf\n");
    out.clear();
    preprocess(src, &[], &mut out);
    assert_eq!(out, "a\ne\nf\n");
}
