//! Who may use the API: bearer tokens for mutations (and optionally renders), a `Host` allowlist against DNS
//! rebinding, cross-site browser requests refused unless their origin is allowed, and CORS (off by default; a
//! tower-http [`CorsLayer`] for `--cors-origins`). Every refusal is a JSON [`ApiError`]: 401 for a missing or wrong
//! token, 403 for a `Host` or a cross-site origin that is not allowed.

use crate::api::error::ApiError;
use axum::extract::{Request, State};
use axum::http::{header, HeaderValue, Method, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::net::IpAddr;
use std::sync::Arc;
use tower_http::cors::{AllowOrigin, CorsLayer};

/// The access rules of a server (`spectravol serve --token ... --allowed-hosts ... --cors-origins ...`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AccessPolicy {
    /// Accepted bearer tokens; none: uploads and deletions are open to whoever reaches the port.
    tokens: Vec<String>,
    /// Renders need a token too (with tokens given).
    pub token_for_renders: bool,
    /// Host names accepted besides `localhost` (and `*.localhost`) and IP literals, which are always accepted;
    /// lower case, an entry starting with `.` accepts every name below it.
    allowed_hosts: Vec<String>,
    /// `--allowed-hosts '*'`: every `Host`.
    any_host: bool,
    /// Origins allowed to read responses and to send cross-site requests (CORS); none by default.
    cors_origins: Vec<HeaderValue>,
    /// `--cors-origins '*'`.
    any_origin: bool,
}

/// What a route needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RouteClass {
    /// `/health*`, `/metrics`: no checks at all (probes and scrapers name the server however they reach it).
    Probe,
    /// Uploads and deletions: a token when tokens are configured.
    Mutation,
    /// Renders: a token with `--token-for-renders`.
    Render,
    /// Everything else (reads, the web client's files).
    Read,
}

impl RouteClass {
    pub fn of(method: &Method, path: &str) -> RouteClass {
        let path = path.trim_end_matches('/');
        match path {
            "/health" | "/health/live" | "/health/ready" | "/metrics" => return RouteClass::Probe,
            "/api/v1/render" => return RouteClass::Render,
            _ => {}
        }
        if let Some(rest) = path.strip_prefix("/api/v1/datasets") {
            if rest.ends_with("/render") && rest.matches('/').count() == 2 {
                return RouteClass::Render;
            }
            if (rest.is_empty() && method == Method::POST) || (method == Method::DELETE && !rest.is_empty()) {
                return RouteClass::Mutation;
            }
        }
        RouteClass::Read
    }
}

impl AccessPolicy {
    /// The rules from the command line: `tokens` (flags and `SPECTRAVOL_TOKEN`) and the lines of `token_file` (blank
    /// lines and `#` comments skipped).
    pub fn new(
        mut tokens: Vec<String>,
        token_file: Option<&std::path::Path>,
        token_for_renders: bool,
        allowed_hosts: &[String],
        cors_origins: &[String],
    ) -> Result<Self, String> {
        if let Some(path) = token_file {
            let text = std::fs::read_to_string(path).map_err(|e| format!("token file {}: {e}", path.display()))?;
            tokens.extend(
                text.lines()
                    .map(str::trim)
                    .filter(|l| !l.is_empty() && !l.starts_with('#'))
                    .map(str::to_string),
            );
        }
        let tokens: Vec<String> = tokens
            .into_iter()
            .map(|t| t.trim().to_string())
            .filter(|t| !t.is_empty())
            .collect();
        if let Some(bad) = tokens
            .iter()
            .find(|t| t.len() < 16 || !t.bytes().all(|b| b.is_ascii_graphic()))
        {
            return Err(format!(
                "tokens must be at least 16 printable ASCII characters without spaces (one of {} is not)",
                if bad.len() < 16 {
                    "them is too short"
                } else {
                    "them has other characters"
                }
            ));
        }
        if token_for_renders && tokens.is_empty() {
            return Err("--token-for-renders needs a token (--token, SPECTRAVOL_TOKEN or --token-file)".into());
        }
        let mut policy = AccessPolicy {
            tokens,
            token_for_renders,
            ..AccessPolicy::default()
        };
        for h in allowed_hosts
            .iter()
            .map(|h| h.trim().to_ascii_lowercase())
            .filter(|h| !h.is_empty())
        {
            if h == "*" {
                policy.any_host = true;
            } else if h.contains(['/', ':', ' ']) {
                return Err(format!(
                    "--allowed-hosts takes host names without scheme or port, got `{h}`"
                ));
            } else {
                policy.allowed_hosts.push(h);
            }
        }
        for o in cors_origins.iter().map(|o| o.trim()).filter(|o| !o.is_empty()) {
            if o == "*" {
                policy.any_origin = true;
                continue;
            }
            let origin = o.trim_end_matches('/');
            let authority = origin
                .strip_prefix("http://")
                .or_else(|| origin.strip_prefix("https://"));
            if authority.is_none_or(|a| a.is_empty() || a.contains('/')) {
                return Err(format!(
                    "--cors-origins takes origins such as https://viewer.example.org, got `{o}`"
                ));
            }
            policy.cors_origins.push(
                HeaderValue::from_str(origin).map_err(|_| format!("--cors-origins: `{o}` is not a valid origin"))?,
            );
        }
        Ok(policy)
    }

    /// Whether any token is configured.
    pub fn has_tokens(&self) -> bool {
        !self.tokens.is_empty()
    }

    /// The CORS layer for `--cors-origins`, or none (no CORS headers: browsers keep other origins from reading).
    pub fn cors_layer(&self) -> Option<CorsLayer> {
        if !self.any_origin && self.cors_origins.is_empty() {
            return None;
        }
        let origins = if self.any_origin {
            AllowOrigin::any()
        } else {
            AllowOrigin::list(self.cors_origins.clone())
        };
        Some(
            CorsLayer::new()
                .allow_origin(origins)
                .allow_methods([Method::GET, Method::POST, Method::DELETE])
                .allow_headers([
                    header::CONTENT_TYPE,
                    header::AUTHORIZATION,
                    header::IF_NONE_MATCH,
                    header::HeaderName::from_static("x-request-id"),
                ])
                .expose_headers(
                    [
                        "etag",
                        "x-cache",
                        "x-render-time-ms",
                        "x-encode-time-ms",
                        "x-renderer",
                        "x-settings",
                        "x-request-id",
                        "x-served-by",
                        "retry-after",
                    ]
                    .map(header::HeaderName::from_static),
                )
                .max_age(std::time::Duration::from_secs(600)),
        )
    }

    fn origin_allowed(&self, origin: Option<&HeaderValue>) -> bool {
        self.any_origin || origin.is_some_and(|o| self.cors_origins.iter().any(|a| a == o))
    }

    /// Whether `host` (a `Host` header's value, port included) may name this server.
    pub fn host_allowed(&self, host: &str) -> bool {
        if self.any_host {
            return true;
        }
        let name = host_name(host).to_ascii_lowercase();
        let name = name.trim_end_matches('.');
        // An IP literal cannot be rebound: a page that sends it is served from that address itself.
        if name.parse::<IpAddr>().is_ok() || name == "localhost" || name.ends_with(".localhost") {
            return true;
        }
        self.allowed_hosts
            .iter()
            .any(|a| a == name || (a.starts_with('.') && (name.ends_with(a.as_str()) || name == &a[1..])))
    }

    /// Whether the request's bearer token is one of the configured ones (compared in constant time per token).
    fn token_error(&self, authorization: Option<&HeaderValue>) -> Option<Response> {
        let Some(value) = authorization else {
            return Some(unauthorized(
                "token_required",
                "this request needs `Authorization: Bearer <token>` (the server was started with --token)",
                "Bearer realm=\"spectravol\"",
            ));
        };
        let given = value
            .to_str()
            .ok()
            .and_then(|v| v.strip_prefix("Bearer ").or_else(|| v.strip_prefix("bearer ")))
            .map(str::trim)
            .unwrap_or("");
        // Every token is compared, so the time does not tell which one nearly matched.
        let matches = self.tokens.iter().fold(false, |found, t| {
            constant_time_eq(t.as_bytes(), given.as_bytes()) | found
        });
        if matches {
            None
        } else {
            Some(unauthorized(
                "invalid_token",
                "the bearer token is not one this server accepts",
                "Bearer realm=\"spectravol\", error=\"invalid_token\"",
            ))
        }
    }

    /// The refusal of a request, if any: `Host`, then cross-site origin, then token.
    pub fn check(&self, req: &Request) -> Option<Response> {
        let class = RouteClass::of(req.method(), req.uri().path());
        if class == RouteClass::Probe {
            return None;
        }
        let headers = req.headers();
        if let Some(host) = headers.get(header::HOST) {
            let host = host.to_str().unwrap_or("");
            if !self.host_allowed(host) {
                return Some(
                    ApiError::new(
                        StatusCode::FORBIDDEN,
                        "host_not_allowed",
                        format!(
                            "Host `{}` is not allowed: localhost, IP addresses and the names of --allowed-hosts \
                             (SPECTRAVOL_ALLOWED_HOSTS) are",
                            host.chars()
                                .filter(|c| c.is_ascii_graphic())
                                .take(255)
                                .collect::<String>()
                        ),
                    )
                    .into_response(),
                );
            }
        }
        // A browser says where a request comes from; another site's page (a form, an <img>, a fetch) may not use
        // the API unless its origin is allowed for CORS.
        let cross_site = headers
            .get("sec-fetch-site")
            .is_some_and(|v| v.as_bytes().eq_ignore_ascii_case(b"cross-site"));
        if cross_site && req.uri().path().starts_with("/api/") && !self.origin_allowed(headers.get(header::ORIGIN)) {
            return Some(
                ApiError::new(
                    StatusCode::FORBIDDEN,
                    "cross_site_request",
                    "requests from another site's pages are refused unless their origin is in --cors-origins",
                )
                .into_response(),
            );
        }
        let needs_token = self.has_tokens()
            && match class {
                RouteClass::Mutation => true,
                RouteClass::Render => self.token_for_renders,
                RouteClass::Probe | RouteClass::Read => false,
            };
        if needs_token {
            if let Some(e) = self.token_error(headers.get(header::AUTHORIZATION)) {
                return Some(e);
            }
        }
        None
    }
}

/// The host of a `Host` header's value: without its port, IPv6 without brackets.
fn host_name(host: &str) -> &str {
    if let Some(rest) = host.strip_prefix('[') {
        return rest.split(']').next().unwrap_or("");
    }
    match host.rsplit_once(':') {
        Some((name, port)) if !name.contains(':') && port.bytes().all(|b| b.is_ascii_digit()) => name,
        _ => host,
    }
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

fn unauthorized(code: &'static str, message: &str, challenge: &'static str) -> Response {
    let mut resp = ApiError::new(StatusCode::UNAUTHORIZED, code, message).into_response();
    resp.headers_mut()
        .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static(challenge));
    resp
}

/// The middleware: refuses what [`AccessPolicy::check`] refuses, before any handler or limit runs.
pub async fn enforce(State(policy): State<Arc<AccessPolicy>>, req: Request, next: Next) -> Response {
    match policy.check(&req) {
        Some(refusal) => refusal,
        None => next.run(req).await,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn routes_are_classified() {
        use RouteClass::*;
        for (method, path, class) in [
            (Method::GET, "/health", Probe),
            (Method::GET, "/health/ready", Probe),
            (Method::GET, "/metrics", Probe),
            (Method::POST, "/api/v1/datasets", Mutation),
            (Method::POST, "/api/v1/datasets/", Mutation),
            (Method::DELETE, "/api/v1/datasets/ds-1", Mutation),
            (Method::GET, "/api/v1/datasets", Read),
            (Method::GET, "/api/v1/datasets/ds-1", Read),
            (Method::GET, "/api/v1/render", Render),
            (Method::POST, "/api/v1/render", Render),
            (Method::POST, "/api/v1/datasets/ds-1/render", Render),
            (Method::GET, "/", Read),
            (Method::GET, "/api/v1/openapi.json", Read),
        ] {
            assert_eq!(RouteClass::of(&method, path), class, "{method} {path}");
        }
    }

    #[test]
    fn hosts_are_checked_by_name_without_port() {
        let default = AccessPolicy::default();
        for ok in [
            "localhost",
            "localhost:8080",
            "LOCALHOST.",
            "app.localhost:1",
            "127.0.0.1:8080",
            "[::1]:8080",
            "10.1.2.3",
            "[fe80::1]",
        ] {
            assert!(default.host_allowed(ok), "{ok}");
        }
        for bad in [
            "evil.example",
            "evil.example:8080",
            "127.0.0.1.nip.io",
            "localhost.evil.example",
            "",
            "x",
        ] {
            assert!(!default.host_allowed(bad), "{bad}");
        }
        let p = AccessPolicy::new(
            vec![],
            None,
            false,
            &["Viewer.Example.org".into(), ".corp.test".into()],
            &[],
        )
        .unwrap();
        for ok in ["viewer.example.org:443", "a.corp.test", "corp.test", "localhost"] {
            assert!(p.host_allowed(ok), "{ok}");
        }
        assert!(!p.host_allowed("evil-corp.test"));
        let any = AccessPolicy::new(vec![], None, false, &["*".into()], &[]).unwrap();
        assert!(any.host_allowed("anything.example"));
        assert!(AccessPolicy::new(vec![], None, false, &["http://x".into()], &[]).is_err());
    }

    #[test]
    fn tokens_come_from_flags_and_files_and_must_be_long() {
        let dir = std::env::temp_dir().join(format!("spectravol-tokens-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("tokens");
        std::fs::write(&file, "# readers and writers\n\n  0123456789abcdef-file \n").unwrap();
        let p = AccessPolicy::new(vec!["0123456789abcdef-flag".into()], Some(&file), false, &[], &[]).unwrap();
        assert_eq!(p.tokens, vec!["0123456789abcdef-flag", "0123456789abcdef-file"]);
        assert!(AccessPolicy::new(vec!["short".into()], None, false, &[], &[]).is_err());
        assert!(AccessPolicy::new(vec!["0123456789abcdef with space".into()], None, false, &[], &[]).is_err());
        assert!(
            AccessPolicy::new(vec![], None, true, &[], &[]).is_err(),
            "renders need a token to ask for"
        );
        assert!(AccessPolicy::new(vec![], Some(&dir.join("missing")), false, &[], &[]).is_err());
        assert!(AccessPolicy::new(vec![], None, false, &[], &["viewer.example.org".into()]).is_err());
        assert!(AccessPolicy::new(vec![], None, false, &[], &["https://viewer.example.org/".into()]).is_ok());
        let _ = std::fs::remove_dir_all(&dir);
        assert!(
            constant_time_eq(b"abc", b"abc") && !constant_time_eq(b"abc", b"abd") && !constant_time_eq(b"a", b"ab")
        );
    }
}
