//! The one error type of the HTTP API. Every failure a client can see is an [`ApiError`], rendered as
//! `{"error": {"code": "...", "message": "...", "field": "camera.distance" | null}}`.

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use std::fmt;

/// An API error: HTTP status, a stable machine-readable `code`, a human message and, for validation errors, the
/// JSON path (or query parameter) of the offending field.
#[derive(Debug, Clone, PartialEq)]
pub struct ApiError {
    pub status: StatusCode,
    pub code: &'static str,
    pub message: String,
    pub field: Option<String>,
    /// Seconds for a `Retry-After` header (503 answers).
    pub retry_after: Option<u32>,
}

#[derive(Serialize)]
struct ErrorBody<'a> {
    error: ErrorDetail<'a>,
}

#[derive(Serialize)]
struct ErrorDetail<'a> {
    code: &'a str,
    message: &'a str,
    field: Option<&'a str>,
}

impl ApiError {
    pub fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> Self {
        ApiError {
            status,
            code,
            message: message.into(),
            field: None,
            retry_after: None,
        }
    }

    pub fn with_field(mut self, field: impl Into<String>) -> Self {
        self.field = Some(field.into());
        self
    }

    /// 400: the request cannot be parsed at all (malformed JSON, bad query syntax, body length mismatch).
    pub fn bad_request(code: &'static str, message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, code, message)
    }

    /// 422: well-formed but semantically invalid value of a named field.
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid_value", message).with_field(field)
    }

    /// 422 for a value outside its allowed range.
    pub fn out_of_range(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::new(StatusCode::UNPROCESSABLE_ENTITY, "out_of_range", message).with_field(field)
    }

    /// 422 for NaN or infinite numbers (JSON `1e400`, query `inf`).
    pub fn not_finite(field: impl Into<String>) -> Self {
        let field = field.into();
        Self::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "not_finite",
            format!("`{field}` must be a finite number"),
        )
        .with_field(field)
    }

    pub fn not_found(code: &'static str, message: impl Into<String>) -> Self {
        Self::new(StatusCode::NOT_FOUND, code, message)
    }

    pub fn payload_too_large(message: impl Into<String>) -> Self {
        Self::new(StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large", message)
    }

    pub fn service_unavailable(code: &'static str, message: impl Into<String>, retry_after: u32) -> Self {
        let mut e = Self::new(StatusCode::SERVICE_UNAVAILABLE, code, message);
        e.retry_after = Some(retry_after);
        e
    }

    pub fn internal(message: impl Into<String>) -> Self {
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", message)
    }

    /// The JSON body as bytes (also used by the `render` CLI command to print errors).
    pub fn to_json(&self) -> String {
        let body = ErrorBody {
            error: ErrorDetail {
                code: self.code,
                message: &self.message,
                field: self.field.as_deref(),
            },
        };
        // Serializing plain strings cannot fail; fall back to a fixed body rather than panic anyway.
        serde_json::to_string(&body)
            .unwrap_or_else(|_| r#"{"error":{"code":"internal","message":"error","field":null}}"#.to_string())
    }
}

impl fmt::Display for ApiError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.field {
            Some(field) => write!(
                f,
                "{} ({}): {} [field {}]",
                self.status.as_u16(),
                self.code,
                self.message,
                field
            ),
            None => write!(f, "{} ({}): {}", self.status.as_u16(), self.code, self.message),
        }
    }
}

impl std::error::Error for ApiError {}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if self.status.is_server_error() {
            tracing::warn!(status = self.status.as_u16(), code = self.code, "{}", self.message);
        } else {
            tracing::debug!(status = self.status.as_u16(), code = self.code, field = ?self.field, "{}", self.message);
        }
        let mut resp = (self.status, self.to_json()).into_response();
        let headers = resp.headers_mut();
        headers.insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
        if let Some(secs) = self.retry_after {
            headers.insert(header::RETRY_AFTER, HeaderValue::from(secs));
        }
        resp
    }
}

/// The service's domain errors as HTTP: the one place their status codes are decided.
impl From<crate::service::error::ServiceError> for ApiError {
    fn from(e: crate::service::error::ServiceError) -> Self {
        use crate::service::backend::RenderFailureKind as Kind;
        use crate::service::error::ServiceError as E;
        let message = e.to_string();
        match e {
            E::DatasetNotFound(_) => ApiError::not_found("dataset_not_found", message).with_field("dataset"),
            E::QueueFull { .. } => ApiError::service_unavailable("queue_full", message, 1),
            E::WorkerStopped => ApiError::service_unavailable("renderer_unavailable", message, 5),
            E::Timeout => ApiError::new(StatusCode::GATEWAY_TIMEOUT, "timeout", message),
            E::RendererUnavailable => {
                ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "renderer_unavailable", message).with_field("renderer")
            }
            E::Render(f) => match f.kind {
                Kind::Unsupported => ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "render_unsupported", f.message),
                Kind::OutOfMemory => ApiError::service_unavailable("out_of_memory", f.message, 5),
                Kind::Device => ApiError::service_unavailable("device_error", f.message, 5),
                Kind::DeviceTimeout => ApiError::service_unavailable("gpu_timeout", f.message, 5),
                Kind::Internal => ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "render_failed", f.message),
                Kind::Stopped => ApiError::new(StatusCode::GATEWAY_TIMEOUT, "timeout", f.message),
            },
            E::Internal(m) => ApiError::internal(m),
        }
    }
}

/// A field with a bad value: 422 naming it.
impl From<crate::service::request::FieldError> for ApiError {
    fn from(e: crate::service::request::FieldError) -> Self {
        use crate::service::request::FieldErrorKind as Kind;
        let code = match e.kind {
            Kind::Invalid => "invalid_value",
            Kind::OutOfRange => "out_of_range",
            Kind::NotFinite => "not_finite",
        };
        ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, code, e.message).with_field(e.field)
    }
}

/// A request that cannot become a job: 404 for its dataset, else 422 naming the field (`JobError::field`).
impl From<crate::service::job::JobError> for ApiError {
    fn from(e: crate::service::job::JobError) -> Self {
        use crate::service::job::JobError as E;
        let (message, field) = (e.to_string(), e.field());
        let code = match e {
            E::Field(f) => return f.into(),
            E::Preset(p) => return p.into(),
            E::Derive(d) => return d.into(),
            E::DatasetNotFound(_) => return ApiError::not_found("dataset_not_found", message).with_field(field),
            E::TooExpensive { .. } => "render_too_expensive",
            E::RendererUnavailable(_) => "renderer_unavailable",
            E::UnknownMaterial { .. } => "unknown_material",
        };
        ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, code, message).with_field(field)
    }
}

/// Materials that cannot be derived from a transfer function: 422 naming the transfer function (or `bands`).
impl From<crate::service::derived::DeriveError> for ApiError {
    fn from(e: crate::service::derived::DeriveError) -> Self {
        ApiError::invalid(e.field(), e.to_string())
    }
}

/// A preset that is unknown, given with a transfer function, or cannot be made for the dataset: 422 naming
/// `preset`.
impl From<crate::service::presets::PresetError> for ApiError {
    fn from(e: crate::service::presets::PresetError) -> Self {
        use crate::service::presets::PresetError;
        let code = match e {
            PresetError::Unknown(_) => "unknown_preset",
            PresetError::WithTransferFunction | PresetError::Build { .. } => "invalid_value",
        };
        ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, code, e.to_string()).with_field("preset")
    }
}
