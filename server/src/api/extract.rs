//! Extractors that turn every way a request can be wrong into an [`ApiError`] naming the field.

use crate::api::error::ApiError;
use crate::config::Limits;
use crate::service::request::{join_path, split_nested, RenderRequest};
use crate::service::state::AppState;
use axum::body::Bytes;
use axum::extract::{FromRequest, Request};
use axum::http::{header, HeaderMap, StatusCode};
use serde::de::DeserializeOwned;
use std::collections::HashMap;
use std::str::FromStr;

/// JSON body deserialized with path tracking and checked with [`Validate`] against the configured limits.
/// Dataset-dependent checks happen later, when the request becomes a job.
pub struct ValidJson<T>(pub T);

/// Checks that need no more than the request and the limits.
pub trait Validate {
    fn validate(&self, limits: &Limits) -> Result<(), ApiError>;
}

impl Validate for RenderRequest {
    fn validate(&self, limits: &Limits) -> Result<(), ApiError> {
        Ok(RenderRequest::validate(self, limits)?)
    }
}

impl<T: DeserializeOwned + Validate> FromRequest<AppState> for ValidJson<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &AppState) -> Result<Self, Self::Rejection> {
        let JsonBody(bytes) = JsonBody::from_request(req, state).await?;
        let value: T = parse_json(&bytes)?;
        value.validate(&state.limits)?;
        Ok(ValidJson(value))
    }
}

/// A JSON body's bytes, unparsed: `Content-Type: application/json` checked (415), the body limit applied (413).
pub struct JsonBody(pub Bytes);

/// 415 with `message` unless the request's `Content-Type` is `media_type` (parameters such as `charset` aside).
pub fn require_media_type(headers: &HeaderMap, media_type: &str, message: &'static str) -> Result<(), ApiError> {
    let matches = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .is_some_and(|m| m.trim().eq_ignore_ascii_case(media_type));
    if matches {
        Ok(())
    } else {
        Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
            message,
        ))
    }
}

impl FromRequest<AppState> for JsonBody {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &AppState) -> Result<Self, Self::Rejection> {
        require_media_type(
            req.headers(),
            "application/json",
            "expected `Content-Type: application/json`",
        )?;
        let bytes = Bytes::from_request(req, state).await.map_err(|rejection| {
            // The body limit (RequestBodyLimitLayer) surfaces here as a 413 rejection.
            if rejection.status() == StatusCode::PAYLOAD_TOO_LARGE {
                ApiError::payload_too_large(format!("JSON body exceeds {} bytes", state.limits.max_json_bytes))
            } else {
                ApiError::bad_request("body_read_failed", rejection.body_text())
            }
        })?;
        Ok(JsonBody(bytes))
    }
}

/// The body of `POST /api/v1/datasets/{id}/render`: a render request whose `dataset` may be left out (the path
/// names it) or must be the path's id (422 `dataset_mismatch` naming `dataset` otherwise); parsed and validated as
/// [`ValidJson`] does.
pub fn render_request_for_dataset(bytes: &[u8], id: &str, limits: &Limits) -> Result<RenderRequest, ApiError> {
    let mut object = match serde_json::from_slice::<serde_json::Value>(bytes) {
        Ok(serde_json::Value::Object(object)) => object,
        // Not a JSON object (or not JSON): the error the plain route gives for the same body.
        _ => {
            let req: RenderRequest = parse_json(bytes)?;
            check_dataset(&req.dataset, id)?;
            req.validate(limits)?;
            return Ok(req);
        }
    };
    match object.get("dataset") {
        None => {
            object.insert("dataset".into(), serde_json::Value::String(id.to_string()));
        }
        Some(serde_json::Value::String(d)) => check_dataset(d, id)?,
        // Not a string: the plain route's type error below names it.
        Some(_) => {}
    }
    let req: RenderRequest =
        serde_path_to_error::deserialize(serde_json::Value::Object(object)).map_err(map_json_error)?;
    req.validate(limits)?;
    Ok(req)
}

fn check_dataset(body: &str, path: &str) -> Result<(), ApiError> {
    if body == path {
        Ok(())
    } else {
        Err(ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "dataset_mismatch",
            format!("the body names dataset `{body}`, the path `{path}`; leave `dataset` out or make them agree"),
        )
        .with_field("dataset"))
    }
}

/// Parses JSON with the failing field's path: syntax errors are 400 `malformed_json`, wrong or unknown fields
/// 422, numbers that overflow to infinity (`1e400`) 422 `not_finite`.
pub fn parse_json<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let value: T = serde_path_to_error::deserialize(&mut de).map_err(map_json_error)?;
    de.end()
        .map_err(|e| ApiError::bad_request("malformed_json", e.to_string()))?;
    Ok(value)
}

fn map_json_error(err: serde_path_to_error::Error<serde_json::Error>) -> ApiError {
    let outer = err.path().to_string();
    let inner = err.into_inner();
    let category = inner.classify();
    let (nested_path, message) = split_nested(&inner.to_string());
    // `?` marks a segment serde_path_to_error could not name (e.g. inside a syntax error); drop those.
    let mut path: String = join_path(&outer, &nested_path)
        .split('.')
        .filter(|s| *s != "?" && !s.is_empty())
        .collect::<Vec<_>>()
        .join(".");
    let field = |p: String| if p.is_empty() { None } else { Some(p) };
    let (status, code) = if message.starts_with("number out of range") {
        (StatusCode::UNPROCESSABLE_ENTITY, "not_finite")
    } else {
        match category {
            serde_json::error::Category::Syntax | serde_json::error::Category::Eof => {
                (StatusCode::BAD_REQUEST, "malformed_json")
            }
            serde_json::error::Category::Io => (StatusCode::BAD_REQUEST, "body_read_failed"),
            serde_json::error::Category::Data => {
                if let Some(name) = unknown_field_name(&message) {
                    // The path usually ends at the unknown key already; name it where it does not.
                    if path.rsplit('.').next() != Some(name.as_str()) {
                        path = join_path(&path, &name);
                    }
                    (StatusCode::UNPROCESSABLE_ENTITY, "unknown_field")
                } else if message.starts_with("missing field") {
                    if let Some(name) = backticked(&message) {
                        path = join_path(&path, &name);
                    }
                    (StatusCode::UNPROCESSABLE_ENTITY, "missing_field")
                } else {
                    (StatusCode::UNPROCESSABLE_ENTITY, "invalid_value")
                }
            }
        }
    };
    ApiError {
        status,
        code,
        message,
        field: field(path),
        retry_after: None,
    }
}

fn backticked(message: &str) -> Option<String> {
    let start = message.find('`')? + 1;
    let len = message[start..].find('`')?;
    Some(message[start..start + len].to_string())
}

fn unknown_field_name(message: &str) -> Option<String> {
    if message.starts_with("unknown field") {
        backticked(message)
    } else {
        None
    }
}

/// Query parameters taken one by one with typed parsing and the parameter name in every error; [`finish`]
/// rejects parameters nobody asked for.
///
/// [`finish`]: QueryParams::finish
pub struct QueryParams {
    params: HashMap<String, String>,
}

impl QueryParams {
    pub fn parse(raw: Option<&str>) -> Result<Self, ApiError> {
        let pairs: Vec<(String, String)> = serde_urlencoded::from_str(raw.unwrap_or(""))
            .map_err(|e| ApiError::bad_request("malformed_query", e.to_string()))?;
        let mut params = HashMap::new();
        for (k, v) in pairs {
            if params.contains_key(&k) {
                return Err(
                    ApiError::bad_request("duplicate_parameter", format!("parameter `{k}` given twice")).with_field(k),
                );
            }
            params.insert(k, v);
        }
        Ok(QueryParams { params })
    }

    pub fn take_str(&mut self, name: &str) -> Option<String> {
        self.params.remove(name)
    }

    pub fn require_str(&mut self, name: &str) -> Result<String, ApiError> {
        self.take_str(name).ok_or_else(|| missing(name))
    }

    /// A number (or anything `FromStr`); floats must be finite.
    pub fn take<T: FromStr + IsFinite>(&mut self, name: &str) -> Result<Option<T>, ApiError> {
        match self.take_str(name) {
            None => Ok(None),
            Some(s) => parse_one(name, &s).map(Some),
        }
    }

    pub fn require<T: FromStr + IsFinite>(&mut self, name: &str) -> Result<T, ApiError> {
        self.take(name)?.ok_or_else(|| missing(name))
    }

    pub fn take_bool(&mut self, name: &str) -> Result<Option<bool>, ApiError> {
        match self.take_str(name).as_deref() {
            None => Ok(None),
            Some("true" | "1" | "yes") => Ok(Some(true)),
            Some("false" | "0" | "no") => Ok(Some(false)),
            Some(other) => Err(ApiError::invalid(
                name,
                format!("`{name}` must be true or false, got `{other}`"),
            )),
        }
    }

    /// A comma-separated list of exactly `N` values (`dims=64,64,32`).
    pub fn take_list<T: FromStr + IsFinite + Copy + Default, const N: usize>(
        &mut self,
        name: &str,
    ) -> Result<Option<[T; N]>, ApiError> {
        let Some(s) = self.take_str(name) else { return Ok(None) };
        let parts: Vec<&str> = s.split(',').collect();
        if parts.len() != N {
            return Err(ApiError::invalid(
                name,
                format!("`{name}` needs {N} comma-separated values, got `{s}`"),
            ));
        }
        let mut out = [T::default(); N];
        for (i, p) in parts.iter().enumerate() {
            out[i] = parse_one(name, p.trim())?;
        }
        Ok(Some(out))
    }

    /// A snake_case enum value, parsed with its serde representation.
    pub fn take_enum<T: DeserializeOwned>(&mut self, name: &str) -> Result<Option<T>, ApiError> {
        match self.take_str(name) {
            None => Ok(None),
            Some(s) => serde_json::from_value(serde_json::Value::String(s.clone()))
                .map(Some)
                .map_err(|e| ApiError::invalid(name, format!("bad `{name}` `{s}`: {e}"))),
        }
    }

    /// A JSON-encoded value (e.g. `transfer_function={"points":[...]}`), field paths prefixed by `name`.
    pub fn take_json<T: DeserializeOwned>(&mut self, name: &str) -> Result<Option<T>, ApiError> {
        match self.take_str(name) {
            None => Ok(None),
            Some(s) => parse_json(s.as_bytes()).map(Some).map_err(|mut e| {
                e.field = Some(join_path(name, e.field.as_deref().unwrap_or("")));
                e
            }),
        }
    }

    /// Fails on any parameter not taken.
    pub fn finish(self) -> Result<(), ApiError> {
        let mut left: Vec<_> = self.params.into_keys().collect();
        left.sort();
        match left.first() {
            None => Ok(()),
            Some(first) => Err(ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                "unknown_field",
                format!("unknown query parameter(s): {}", left.join(", ")),
            )
            .with_field(first.clone())),
        }
    }
}

fn missing(name: &str) -> ApiError {
    ApiError::new(
        StatusCode::UNPROCESSABLE_ENTITY,
        "missing_field",
        format!("missing query parameter `{name}`"),
    )
    .with_field(name)
}

fn parse_one<T: FromStr + IsFinite>(name: &str, s: &str) -> Result<T, ApiError> {
    let v: T = s
        .parse()
        .map_err(|_| ApiError::invalid(name, format!("cannot parse `{name}` from `{s}`")))?;
    if !v.is_finite_value() {
        return Err(ApiError::not_finite(name));
    }
    Ok(v)
}

/// Finiteness for query numbers: Rust's float parser accepts `inf` and `NaN`.
pub trait IsFinite {
    fn is_finite_value(&self) -> bool {
        true
    }
}

impl IsFinite for f32 {
    fn is_finite_value(&self) -> bool {
        self.is_finite()
    }
}
impl IsFinite for f64 {
    fn is_finite_value(&self) -> bool {
        self.is_finite()
    }
}
impl IsFinite for u32 {}
impl IsFinite for u64 {}
impl IsFinite for usize {}
