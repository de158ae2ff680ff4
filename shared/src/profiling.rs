//! The scene the profiling tools time: the built-in head phantom (256x256x225) framed as the service frames it, from
//! the arguments `frame_time` (the CPU renderer, this crate's example) and `gpu_frame_time` (the GPU path,
//! spectravol-server's example) share: `[rgba|spectral|point] [SIZE] [FRAMES] [GRADIENTS] [VARIANT]
//! [midpoint|samples]`, `VARIANT` each tool's own. One parser and one scene for both, so that the two time the
//! same frame.

use std::sync::Arc;

use crate::presets::Builtin;
use crate::render::background::BackgroundImage;
use crate::render::scene::Gradients;
use crate::render::shading::ShadeAt;
use crate::render::{Classification, KmSampling, SceneBuilder};
use crate::spectrum::WavelengthGrid;
use crate::volume::gradient::{GradientOperator, GradientVolume, Smoothing};
use crate::volume::Volume;

/// The built-in dataset the tools profile.
pub const PRESET: Builtin = Builtin::Head;

/// An error of the profiling tools: a bad argument, or a scene that could not be built.
pub type ProfileError = Box<dyn std::error::Error>;

/// What is composited: RGBA, or 31-band KM pre-integrated or at point samples.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum ProfileMode {
    Rgba,
    Spectral,
    Point,
}

/// Where shading gradients come from.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum ProfileGradients {
    /// Central differences of the volume's values at each sample (`Gradients::OnTheFly`).
    OnTheFly,
    /// A precomputed, binomially smoothed gradient volume.
    Precomputed,
    /// Central differences read from packed per-voxel ones, as the service serves on-the-fly gradients.
    Packed,
}

/// The parsed arguments.
#[derive(Clone, Debug)]
pub struct ProfileArgs {
    pub mode: ProfileMode,
    pub size: u32,
    pub frames: usize,
    pub gradients: ProfileGradients,
    /// The fifth argument, which each tool reads its own way (`None` where not given).
    pub variant: Option<String>,
    pub shade_at: ShadeAt,
}

impl ProfileArgs {
    /// The arguments after the program's name; `gradients` where they name none. Unknown words are errors that list
    /// the accepted ones.
    pub fn parse(mut args: impl Iterator<Item = String>, gradients: ProfileGradients) -> Result<Self, ProfileError> {
        let mode = match args.next().as_deref() {
            None | Some("rgba") => ProfileMode::Rgba,
            Some("spectral") => ProfileMode::Spectral,
            Some("point") => ProfileMode::Point,
            Some(other) => return Err(format!("unknown mode {other:?} (rgba, spectral, point)").into()),
        };
        let size = args.next().map(|s| s.parse()).transpose()?.unwrap_or(512);
        let frames = args.next().map(|s| s.parse()).transpose()?.unwrap_or(3);
        let gradients = match args.next().as_deref() {
            None => gradients,
            Some("on-the-fly") => ProfileGradients::OnTheFly,
            Some("precomputed") => ProfileGradients::Precomputed,
            Some("packed") => ProfileGradients::Packed,
            Some(other) => {
                return Err(format!("unknown gradients {other:?} (on-the-fly, precomputed, packed)").into());
            }
        };
        let variant = args.next();
        let shade_at = match args.next().as_deref() {
            None | Some("midpoint") => ShadeAt::SegmentMidpoint,
            Some("samples") => ShadeAt::SamplePoints,
            Some(other) => return Err(format!("unknown shading point {other:?} (midpoint, samples)").into()),
        };
        Ok(Self {
            mode,
            size,
            frames,
            gradients,
            variant,
            shade_at,
        })
    }

    /// The head phantom's scene builder for these arguments, with its classification: the preset's camera,
    /// background, transfer function or material map, KM sampling and shading point. Its gradients are left on the
    /// fly: [`ProfileArgs::gradients_of`] gives the others, for the tool to time or not.
    pub fn head(&self) -> Result<(SceneBuilder, Classification), ProfileError> {
        let preset = PRESET;
        let volume = Arc::new(preset.generate()?);
        let grid = Arc::new(WavelengthGrid::paper());
        let classification = match self.mode {
            ProfileMode::Rgba => Classification::Rgba(preset.transfer_function(&volume)),
            ProfileMode::Spectral | ProfileMode::Point => Classification::Spectral {
                map: preset.material_map(&volume, &grid, false)?,
                grid,
            },
        };
        let mut b = SceneBuilder::new(volume.clone(), preset.camera(&volume), self.size, self.size);
        b.background = Arc::new(BackgroundImage::from_pattern(preset.background()));
        b.km_sampling = if self.mode == ProfileMode::Point {
            KmSampling::Point
        } else {
            KmSampling::Preintegrated
        };
        if let Some(sh) = &mut b.shading {
            sh.at = self.shade_at;
        }
        Ok((b, classification))
    }

    /// The gradients these arguments ask for, computed from `volume` (`None`: on the fly, the builder's default).
    pub fn gradients_of(&self, volume: &Volume) -> Option<Gradients> {
        match self.gradients {
            ProfileGradients::OnTheFly => None,
            ProfileGradients::Precomputed => Some(Gradients::Precomputed(Arc::new(GradientVolume::compute(
                volume,
                GradientOperator::CentralDifference,
                Smoothing::Binomial,
            )))),
            ProfileGradients::Packed => Some(Gradients::CentralPacked(Arc::new(GradientVolume::central_differences(
                volume,
            )))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> Result<ProfileArgs, ProfileError> {
        ProfileArgs::parse(args.iter().map(|s| s.to_string()), ProfileGradients::Packed)
    }

    #[test]
    fn arguments_parse_with_their_defaults_and_reject_unknown_words() {
        let a = parse(&[]).unwrap();
        assert_eq!(
            (a.mode, a.size, a.frames, a.gradients),
            (ProfileMode::Rgba, 512, 3, ProfileGradients::Packed)
        );
        assert_eq!((a.variant, a.shade_at), (None, ShadeAt::SegmentMidpoint));
        let a = parse(&["point", "64", "2", "on-the-fly", "hardware", "samples"]).unwrap();
        assert_eq!(
            (a.mode, a.size, a.frames, a.gradients),
            (ProfileMode::Point, 64, 2, ProfileGradients::OnTheFly)
        );
        assert_eq!(
            (a.variant.as_deref(), a.shade_at),
            (Some("hardware"), ShadeAt::SamplePoints)
        );
        for (bad, named) in [
            (&["hsv"][..], "mode"),
            (&["rgba", "big"], "invalid digit"),
            (&["rgba", "64", "1", "sobel"], "gradients"),
            (&["rgba", "64", "1", "packed", "volume", "back"], "shading point"),
        ] {
            let e = parse(bad).unwrap_err().to_string();
            assert!(e.contains(named), "{bad:?}: {e}");
        }
    }

    #[test]
    fn the_head_scene_follows_the_arguments() {
        let a = parse(&["spectral", "8", "1", "precomputed", "volume", "samples"]).unwrap();
        let (mut b, classification) = a.head().unwrap();
        assert!(matches!(classification, Classification::Spectral { .. }));
        assert_eq!(b.km_sampling, KmSampling::Preintegrated);
        assert_eq!(b.shading.as_ref().map(|sh| sh.at), Some(ShadeAt::SamplePoints));
        let gradients = a.gradients_of(&b.volume);
        assert!(matches!(gradients, Some(Gradients::Precomputed(_))));
        b.gradients = gradients.unwrap();
        let scene = b.build(&classification).unwrap();
        assert_eq!((scene.width, scene.height), (8, 8));
    }
}
