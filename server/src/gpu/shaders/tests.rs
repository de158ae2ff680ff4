use super::*;
use std::mem::{offset_of, size_of};

fn source(v: &ShaderVariant) -> String {
    shader_source(v).unwrap_or_else(|e| panic!("{}: {e}", v.label()))
}

fn parse(v: &ShaderVariant) -> naga::Module {
    let src = source(v);
    match naga::front::wgsl::parse_str(&src) {
        Ok(m) => m,
        Err(e) => panic!("{}: {}", v.label(), e.emit_to_string(&src)),
    }
}

#[test]
fn every_variant_parses_and_validates() {
    let all = ShaderVariant::all();
    // RGBA, KM and KM segments (per band count): 2 unshaded + 8 shaded, each with hardware filtering too, and each
    // in the volume, isosurface and mixed styles, the shaded surface styles with shadows too (3 or 5 styles);
    // refractive and dispersive per band count: 8 unshaded (3 styles) + 8 shaded (5 styles), exact filtering only.
    // Shaded (and refracting) variants take 4 gradient sources: precomputed, central, Sobel, packed central.
    // RGBA's hardware-filtering variants that composite volume samples (volume and mixed styles, the shaded mixed
    // one with shadows too) come with the table through the sampler as well.
    let straight = 2 * 2 * 3 + 8 * 2 * 5;
    let refracting = 8 * 3 + 8 * 5;
    let sampled_table = 2 * 2 + 8 * 3;
    assert_eq!(
        all.len(),
        straight + sampled_table + 4 * (2 * straight + 2 * refracting),
        "{} variants",
        all.len()
    );
    for v in &all {
        let module = parse(v);
        let src = source(v);
        // All capabilities, and the minimal set the renderer requires (f16 packing, downlevel SHADER_F16_IN_F32).
        for caps in [naga::valid::Capabilities::all(), REQUIRED_CAPABILITIES] {
            let mut validator = naga::valid::Validator::new(naga::valid::ValidationFlags::all(), caps);
            let info = match validator.validate(&module) {
                Ok(info) => info,
                Err(e) => panic!("{} ({caps:?}): {}", v.label(), e.emit_to_string(&src)),
            };
            // The renderer's layout comes from the pipeline, which leaves out bindings its entry point never
            // reads: a declared binding must be used, or the bind group would not match the layout.
            let entry = info.get_entry_point(0);
            for (handle, global) in module.global_variables.iter() {
                if global.binding.is_some() {
                    assert!(
                        !entry[handle].is_empty(),
                        "{}: {:?} declared but unused by the entry point",
                        v.label(),
                        global.name
                    );
                }
            }
        }
    }
}

#[test]
fn variants_contain_only_their_code() {
    for v in ShaderVariant::all() {
        let src = source(&v);
        assert_eq!(src.contains("fn bend("), v.mode.refracts(), "{}", v.label());
        assert_eq!(src.contains("fn lit_at("), v.shading, "{}", v.label());
        let surfaces = v.style != ShaderStyle::Volume;
        assert_eq!(src.contains("fn first_crossing("), surfaces, "{}", v.label());
        assert_eq!(src.contains("fn shadow_"), v.shadows, "{}", v.label());
        assert_eq!(src.contains("light_tab"), v.uses_light_table(), "{}", v.label());
        assert!(!v.shadows || (surfaces && v.shading), "{}", v.label());
        assert_eq!(src.contains("empty_bricks"), v.empty_space_skipping, "{}", v.label());
        let dispersive = matches!(v.mode, ShaderMode::KmDispersive { .. });
        assert_eq!(src.contains("fn shares_samples("), dispersive, "{}", v.label());
        assert_eq!(src.contains("grad_tex"), v.uses_gradient_texture(), "{}", v.label());
        assert_eq!(src.contains("fn gradient("), v.needs_gradient(), "{}", v.label());
        let packed = v.needs_gradient() && v.gradients == GradientMode::CentralPacked;
        assert_eq!(src.contains("fn face_attenuation("), packed, "{}", v.label());
        let segments = matches!(v.mode, ShaderMode::KmSegments { .. });
        let volume = v.style != ShaderStyle::Isosurface;
        assert_eq!(src.contains("fn seg_lookup("), segments && volume, "{}", v.label());
        assert_eq!(
            src.contains("km_table"),
            !segments && v.mode != ShaderMode::Rgba && volume,
            "{}",
            v.label()
        );
        assert_eq!(
            src.contains("fn partial_layer4("),
            v.mode != ShaderMode::Rgba && volume,
            "{}",
            v.label()
        );
        // The table through the sampler exactly where asked, and only in RGBA volume styles with hardware filtering.
        let sampled_table = src.contains("textureSampleLevel(pre_table");
        assert_eq!(sampled_table, v.filtered_table, "{}", v.label());
        assert!(
            !v.filtered_table || (v.hardware_filtering && v.mode == ShaderMode::Rgba && volume),
            "{}",
            v.label()
        );
        assert!(!src.contains("//#"), "{}: unprocessed directive", v.label());
    }
}

#[test]
fn the_filtered_table_follows_hardware_filtering_whatever_the_order_of_choices() {
    let rgba = ShaderVariant::new(ShaderMode::Rgba, true, GradientMode::CentralPacked, true);
    let v = rgba.with_hardware_filtering(true).with_filtered_table(true);
    assert!(
        v.filtered_table && v.label().ends_with("-hwfilter-hwtable"),
        "{}",
        v.label()
    );
    // Dropping hardware filtering or taking the isosurface style (no table) drops it too, in either order.
    assert!(!v.with_hardware_filtering(false).filtered_table);
    assert!(!v.with_style(ShaderStyle::Isosurface, false).filtered_table);
    assert!(v.with_style(ShaderStyle::Mixed, true).filtered_table);
    assert!(
        !rgba.with_filtered_table(true).filtered_table,
        "exact filtering keeps the table's loads"
    );
    let km = ShaderVariant::new(ShaderMode::Km { bands: 31 }, true, GradientMode::CentralPacked, true);
    assert!(
        !km.with_hardware_filtering(true)
            .with_filtered_table(true)
            .filtered_table
    );
    // All variants hold both forms of the RGBA table lookup under hardware filtering.
    let all = ShaderVariant::all();
    assert!(all.contains(&v) && all.contains(&v.with_filtered_table(false)));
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
        ("km_exact", offset_of!(FrameParams, km_exact)),
        ("seg_entries", offset_of!(FrameParams, seg_entries)),
        ("row_offset", offset_of!(FrameParams, row_offset)),
        ("gradient_unit", offset_of!(FrameParams, gradient_unit)),
        ("col_offset", offset_of!(FrameParams, col_offset)),
        ("specular", offset_of!(FrameParams, specular)),
        ("shininess", offset_of!(FrameParams, shininess)),
        ("light_dir", offset_of!(FrameParams, light_dir)),
        ("headlight", offset_of!(FrameParams, headlight)),
        ("light_colour", offset_of!(FrameParams, light_colour)),
        ("iso_count", offset_of!(FrameParams, iso_count)),
        ("iso_values", offset_of!(FrameParams, iso_values)),
        ("iso_opacity", offset_of!(FrameParams, iso_opacity)),
        ("iso_colour", offset_of!(FrameParams, iso_colour)),
        ("shade_fraction", offset_of!(FrameParams, shade_fraction)),
        ("value_scale", offset_of!(FrameParams, value_scale)),
    ];
    assert_eq!(members.len(), rust.len());
    for (m, (name, off)) in members.iter().zip(rust) {
        assert_eq!(m.name.as_deref(), Some(*name));
        assert_eq!(m.offset as usize, *off, "offset of {name}");
    }
    assert_eq!(span as usize, size_of::<FrameParams>());
}

#[test]
fn header_constants_are_the_rust_values_bit_for_bit() {
    for v in ShaderVariant::all() {
        let module = parse(&v);
        let value = |name: &str| {
            let (_, c) = module
                .constants
                .iter()
                .find(|(_, c)| c.name.as_deref() == Some(name))
                .unwrap_or_else(|| panic!("{}: no constant {name}", v.label()));
            module.global_expressions[c.init].clone()
        };
        for (name, x) in f32_constants(&v) {
            match value(name) {
                naga::Expression::Literal(naga::Literal::F32(y)) => {
                    assert_eq!(
                        y.to_bits(),
                        x.to_bits(),
                        "{}: {name} = {y:e}, Rust has {x:e}",
                        v.label()
                    )
                }
                e => panic!("{}: {name} is {e:?}", v.label()),
            }
        }
        for (name, x) in u32_constants(&v) {
            assert!(
                matches!(value(name), naga::Expression::Literal(naga::Literal::U32(y)) if y == x),
                "{}: {name}",
                v.label()
            );
        }
        assert!(
            matches!(
                value("WORKGROUP_SIZE"),
                naga::Expression::Literal(naga::Literal::U32(WORKGROUP))
            ),
            "{}",
            v.label()
        );
        assert_eq!(module.entry_points.len(), 1);
        let ep = &module.entry_points[0];
        assert_eq!(ep.name, ENTRY_POINT);
        assert_eq!(ep.workgroup_size, [WORKGROUP, WORKGROUP, 1], "{}", v.label());
    }
}

#[test]
fn f32_literals_round_trip() {
    let values = [
        BIG,
        MIN_POSITIVE,
        SAME_INDEX,
        SAME_DIRECTION,
        0.0,
        -0.0,
        1.0,
        0.1,
        f32::MAX,
        f32::MIN,
        f32::EPSILON,
        1.0e-45, // the smallest subnormal
        std::f32::consts::PI,
    ];
    for x in values {
        let lit = f32_literal(x);
        let digits = lit.strip_suffix('f').unwrap_or_else(|| panic!("{lit}: no f suffix"));
        let y: f32 = digits.parse().unwrap_or_else(|e| panic!("{lit}: {e}"));
        assert_eq!(y.to_bits(), x.to_bits(), "{lit}");
    }
    // The same values as the literals the WGSL files typed before the header declared the constants, as naga reads
    // those.
    let old = "const BIG: f32 = 3.0e38;\nconst MIN_POSITIVE: f32 = 1.17549435e-38;\nconst SAME_INDEX: f32 = 1e-6;\n\
               const SAME_DIRECTION: f32 = 1e-6;\n";
    let module = naga::front::wgsl::parse_str(old).unwrap_or_else(|e| panic!("{}", e.emit_to_string(old)));
    let rust = [
        ("BIG", BIG),
        ("MIN_POSITIVE", MIN_POSITIVE),
        ("SAME_INDEX", SAME_INDEX),
        ("SAME_DIRECTION", SAME_DIRECTION),
    ];
    for (name, x) in rust {
        let (_, c) = module
            .constants
            .iter()
            .find(|(_, c)| c.name.as_deref() == Some(name))
            .unwrap_or_else(|| panic!("no constant {name}"));
        match module.global_expressions[c.init] {
            naga::Expression::Literal(naga::Literal::F32(y)) => assert_eq!(y.to_bits(), x.to_bits(), "{name}"),
            ref e => panic!("{name} is {e:?}"),
        }
    }
}

#[test]
fn declared_bindings_are_exactly_the_bound_ones() {
    for v in ShaderVariant::all() {
        let module = parse(&v);
        let mut declared: Vec<(u32, u32, String)> = module
            .global_variables
            .iter()
            .filter_map(|(_, g)| {
                let b = g.binding.as_ref()?;
                Some((b.group, b.binding, g.name.clone().unwrap_or_default()))
            })
            .collect();
        declared.sort();
        // The renderer binds `bindings(v)`, each at `index()` of `BIND_GROUP`.
        let bound: Vec<(u32, u32, String)> = bindings(&v)
            .into_iter()
            .map(|b| {
                let decl = b
                    .declaration(&v)
                    .unwrap_or_else(|| panic!("{b:?} bound but not declared"));
                // `var<space, access> NAME: TYPE;`
                let before_type = decl.split(':').next().unwrap_or_default();
                let name = before_type.split_whitespace().last().unwrap_or_default().to_string();
                (BIND_GROUP, b.index(), name)
            })
            .collect();
        assert_eq!(declared, bound, "{}", v.label());
    }
}

#[test]
fn binding_indices_are_unique_and_all_listed() {
    let mut seen = std::collections::HashSet::new();
    for b in Binding::ALL {
        assert!(seen.insert(b.index()), "{b:?}: index {} used twice", b.index());
    }
    // ALL is in index order and complete: every variant's bindings come from it.
    assert!(Binding::ALL.windows(2).all(|w| w[0].index() < w[1].index()));
    assert_eq!(Binding::ALL.len(), Binding::LightTable.index() as usize + 1);
    for v in ShaderVariant::all() {
        let b = bindings(&v);
        for always in [Binding::Params, Binding::Volume, Binding::Output, Binding::Background] {
            assert!(b.contains(&always), "{}: {always:?}", v.label());
        }
        assert_eq!(
            b.contains(&Binding::ModeTable),
            v.style != ShaderStyle::Isosurface,
            "{}",
            v.label()
        );
        assert_eq!(b.contains(&Binding::LightTable), v.uses_light_table(), "{}", v.label());
        assert_eq!(b.contains(&Binding::GradientTexture), v.uses_gradient_texture());
        assert_eq!(b.contains(&Binding::VolumeSampler), v.hardware_filtering);
        assert_eq!(b.contains(&Binding::Weights), v.mode != ShaderMode::Rgba);
        assert_eq!(b.contains(&Binding::Ior), v.mode.refracts());
        assert_eq!(b.contains(&Binding::EmptyBricks), v.empty_space_skipping);
    }
}

fn run(src: &str, flags: &[Flag]) -> Result<String, PreprocessError> {
    let mut out = String::new();
    preprocess(src, flags, &mut out).map(|()| out)
}

#[test]
fn preprocessor_handles_else_and_nesting() {
    let src = "a\n//#if SHADING\nb\n//#if ESS\nc\n//#else\nd\n//#endif\n//#else\ne\n//#endif\nf\n";
    assert_eq!(run(src, &[Flag::Shading]).as_deref(), Ok("a\nb\nd\nf\n"));
    assert_eq!(run(src, &[Flag::Shading, Flag::Ess]).as_deref(), Ok("a\nb\nc\nf\n"));
    assert_eq!(run(src, &[Flag::Ess]).as_deref(), Ok("a\ne\nf\n"));
    assert_eq!(run(src, &[]).as_deref(), Ok("a\ne\nf\n"));
    // Indented directives, three levels, an inner block inside an else branch.
    let deep = "//#if ESS\n  //#if SHADING\n    //#if DISPERSIVE\nx\n    //#endif\n  //#else\n    //#if GRAD_CD\ny\n                    //#endif\n  //#endif\n//#endif\nz\n";
    assert_eq!(
        run(deep, &[Flag::Ess, Flag::Shading, Flag::Dispersive]).as_deref(),
        Ok("x\nz\n")
    );
    assert_eq!(run(deep, &[Flag::Ess, Flag::GradCd]).as_deref(), Ok("y\nz\n"));
    assert_eq!(
        run(deep, &[Flag::GradCd, Flag::Shading, Flag::Dispersive]).as_deref(),
        Ok("z\n")
    );
    // Every flag a variant can have is a name the preprocessor accepts.
    for f in Flag::ALL {
        assert_eq!(Flag::from_name(f.name()), Some(f));
        let src = format!("//#if {}\nyes\n//#else\nno\n//#endif\n", f.name());
        assert_eq!(run(&src, &[f]).as_deref(), Ok("yes\n"));
        assert_eq!(run(&src, &[]).as_deref(), Ok("no\n"));
    }
}

#[test]
fn preprocessor_rejects_malformed_directives() {
    use PreprocessError as E;
    let cases: &[(&str, E)] = &[
        ("a\n//#else\nb\n", E::ElseWithoutIf { line: 2 }),
        ("//#if ESS\n//#endif\n//#endif\n", E::EndifWithoutIf { line: 3 }),
        ("//#endif\n", E::EndifWithoutIf { line: 1 }),
        (
            "x\n//#if ESS\na\n//#else\nb\n//#else\nc\n//#endif\n",
            E::SecondElse { line: 6, opened: 2 },
        ),
        ("//#if ESS\na\n", E::Unclosed { line: 1 }),
        ("//#if ESS\n//#if SHADING\n//#endif\n", E::Unclosed { line: 1 }),
        ("//#if ESS\n//#endif\n//#if SHADING\n//#else\n", E::Unclosed { line: 3 }),
        ("//#if\n//#endif\n", E::MissingFlag { line: 1 }),
        ("//#if   \n//#endif\n", E::MissingFlag { line: 1 }),
        (
            "//#if NOPE\n//#endif\n",
            E::UnknownFlag {
                line: 1,
                flag: "NOPE".into(),
            },
        ),
        (
            "//#if shading\n//#endif\n",
            E::UnknownFlag {
                line: 1,
                flag: "shading".into(),
            },
        ),
        (
            "//#if ESS SHADING\n//#endif\n",
            E::UnknownFlag {
                line: 1,
                flag: "ESS SHADING".into(),
            },
        ),
        (
            "a\n//#ifdef ESS\n//#endif\n",
            E::UnknownDirective {
                line: 2,
                directive: "//#ifdef ESS".into(),
            },
        ),
        (
            "//#elif ESS\n",
            E::UnknownDirective {
                line: 1,
                directive: "//#elif ESS".into(),
            },
        ),
        (
            "//#if ESS\n//#endif ESS\n",
            E::UnknownDirective {
                line: 2,
                directive: "//#endif ESS".into(),
            },
        ),
        (
            "//#if ESS\n//#else ESS\n//#endif\n",
            E::UnknownDirective {
                line: 2,
                directive: "//#else ESS".into(),
            },
        ),
        (
            "//#\n",
            E::UnknownDirective {
                line: 1,
                directive: "//#".into(),
            },
        ),
    ];
    for (src, want) in cases {
        // Whatever the flags, a malformed source is an error (and the message names the line).
        for flags in [&[][..], &Flag::ALL[..]] {
            let got = run(src, flags);
            assert_eq!(got.as_ref(), Err(want), "{src:?} with {flags:?}");
        }
        let line = match want {
            E::ElseWithoutIf { line }
            | E::EndifWithoutIf { line }
            | E::SecondElse { line, .. }
            | E::Unclosed { line }
            | E::MissingFlag { line }
            | E::UnknownFlag { line, .. }
            | E::UnknownDirective { line, .. } => *line,
        };
        assert!(want.to_string().starts_with(&format!("line {line}: ")), "{want}");
    }
    let e = ShaderSourceError {
        file: "ess.wgsl",
        error: E::Unclosed { line: 4 },
    };
    assert_eq!(e.to_string(), "ess.wgsl: line 4: //#if never closed by an //#endif");
}

#[test]
fn plain_comments_are_not_directives() {
    let src = "// #if is only a directive without the space\n//! //#if inside a comment\nx // //#endif\n";
    assert_eq!(run(src, &[]).as_deref(), Ok(src));
}

/// `index_of` (common.wgsl) converts a whole number by the bits of 2^23 + x. WGSL's f32 addition is correctly
/// rounded, as Rust's is, so the identity checked here is the shader's: it gives x for every whole number up to
/// `INDEX_MAX`, and past 2^23 it would not.
#[test]
fn index_of_is_the_conversion_for_every_whole_number_it_takes() {
    let common = include_str!("common.wgsl");
    assert!(common.contains("const INDEX_MAX: f32 = 8388607.0;"));
    assert!(common.contains("return bitcast<u32>(x + 8388608.0) - 0x4b000000u;"));
    assert!(common.contains("bitcast<vec3<u32>>(x + vec3<f32>(8388608.0)) - vec3<u32>(0x4b000000u)"));
    let index_of = |x: f32| (x + 8_388_608.0f32).to_bits().wrapping_sub(0x4b00_0000);
    for i in 0..=8_388_607u32 {
        assert_eq!(index_of(i as f32), i);
    }
    assert_eq!(8_388_607.0f32 as u32, 8_388_607);
    assert_ne!(index_of(8_388_609.0), 8_388_609);
}
