//! The `render` command's scene files: a JSON render request body rendered to image bytes, outside the async
//! runtime, through the same validation, job resolution and encoding as `POST /api/v1/render`.

use crate::api::encode::encode_frame;
use crate::api::error::ApiError;
use crate::api::extract::parse_json;
use crate::service::job::Progress;
use crate::service::request::RenderRequest;
use crate::service::state::AppState;
use crate::service::worker::RenderOutput;

/// Renders `scene` (a render request body) to image bytes (PNG unless the scene gives `format`), blocking,
/// reporting finished rows to `progress`.
pub fn render_scene(state: &AppState, scene: &[u8], progress: &Progress) -> Result<(RenderOutput, Vec<u8>), ApiError> {
    let req: RenderRequest = parse_json(scene)?;
    let encoding = req.encoding();
    let mut job = state.prepare(req)?;
    job.progress = progress.clone();
    let out = state.render_blocking(job)?;
    let bytes = encode_frame(&out.image, encoding).map_err(ApiError::internal)?;
    Ok((out, bytes))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::testing::test_state;

    #[test]
    fn render_scene_outside_the_runtime() {
        let state = test_state();
        let render = |scene: &[u8]| render_scene(&state, scene, &Progress::default());
        let (out, png) = render(br#"{"dataset": "cube", "width": 12, "height": 7}"#).unwrap();
        assert_eq!((out.image.width, out.image.height), (12, 7));
        assert_eq!(image::load_from_memory(&png).unwrap().width(), 12);
        let err = render(br#"{"dataset": "cube", "width": 0, "height": 7}"#).unwrap_err();
        assert_eq!(err.field.as_deref(), Some("width"));
        let (_, jpeg) = render(br#"{"dataset": "cube", "width": 12, "height": 7, "format": "jpeg"}"#).unwrap();
        assert_eq!(image::guess_format(&jpeg).unwrap(), image::ImageFormat::Jpeg);
        let err = render(br#"{"dataset": "nope", "width": 12, "height": 7}"#).unwrap_err();
        assert_eq!(err.code, "dataset_not_found");
    }
}
