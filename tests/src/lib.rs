//! The harness the integration tests in tests/tests/ share (they link this crate as `spectravol_tests`): the HTTP
//! clients that talk to the service under test and to chromedriver, and the [`Response`] they hand back.
//!
//! Both clients are `reqwest` with its defaults off: HTTP/1.1 only, no TLS, no proxy (loopback only, whatever
//! `HTTP_PROXY` says), and no connection pool, so every request opens its own connection, as a fresh browser tab or
//! `curl` would. Each has a connect timeout ([`CONNECT_TIMEOUT`]) and a total timeout per request
//! ([`DEFAULT_TIMEOUT`] unless changed with `with_timeout`). [`Client`] blocks, for the plain `#[test]`s (it must not
//! be used inside a tokio runtime); [`AsyncClient`] is for the `#[tokio::test]`s. The `try_send` methods return the
//! transport error; the others panic with the method, the URL and the error.

use std::net::SocketAddr;
use std::time::Duration;

pub use reqwest::header::HeaderMap;
pub use reqwest::Method;
use serde_json::Value;

/// How long a request may wait for its connection.
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(10);
/// How long a request may take in all, from connecting to the last byte of the answer's body.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(60);

/// What a request sends.
#[derive(Clone, Debug, Default)]
pub enum Body {
    /// No body and no `Content-Type`.
    #[default]
    Empty,
    /// A JSON value, serialised, with `Content-Type: application/json`.
    Json(Value),
    /// These bytes as they are, with this `Content-Type`: JSON text that need not parse, raw voxels, anything.
    Raw { content_type: String, bytes: Vec<u8> },
}

impl Body {
    pub fn raw(content_type: &str, bytes: impl Into<Vec<u8>>) -> Body {
        Body::Raw {
            content_type: content_type.to_string(),
            bytes: bytes.into(),
        }
    }

    /// JSON text sent as written, so that a test can send JSON that is broken on purpose.
    pub fn json_text(text: &str) -> Body {
        Body::raw("application/json", text)
    }
}

/// An answer, read to its end.
#[derive(Debug)]
pub struct Response {
    pub status: u16,
    /// Looked up without regard to case, as [`Response::header`] does.
    pub headers: HeaderMap,
    pub body: Vec<u8>,
}

impl Response {
    /// The header's value, if it is there and is text.
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers.get(name).and_then(|v| v.to_str().ok())
    }

    /// The body as text, invalid UTF-8 replaced: for messages.
    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }

    /// The body as JSON; panics with the body if it is not.
    pub fn json(&self) -> Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&self.body)))
    }

    /// The service's `error.field` (`""` without one); panics if the body is not JSON.
    pub fn error_field(&self) -> String {
        self.json()["error"]["field"].as_str().unwrap_or("").to_string()
    }

    /// The body as a PNG, as RGB; panics with the status and body unless the answer is `image/png`.
    pub fn png(&self) -> image::RgbImage {
        assert_eq!(
            self.header("content-type"),
            Some("image/png"),
            "status {}: {}",
            self.status,
            String::from_utf8_lossy(&self.body)
        );
        image::load_from_memory(&self.body).expect("a PNG").to_rgb8()
    }
}

/// `http://{addr}`.
fn base_url(addr: SocketAddr) -> String {
    format!("http://{addr}")
}

/// A blocking client for the server at one address. Cheap to clone; the clones share one background thread.
#[derive(Clone, Debug)]
pub struct Client {
    addr: SocketAddr,
    base: String,
    timeout: Duration,
    inner: reqwest::blocking::Client,
}

impl Client {
    /// A client for `addr` with the [`DEFAULT_TIMEOUT`]. Not inside a tokio runtime: use [`AsyncClient`] there.
    pub fn new(addr: SocketAddr) -> Client {
        let inner = reqwest::blocking::Client::builder()
            .connect_timeout(CONNECT_TIMEOUT)
            .timeout(DEFAULT_TIMEOUT)
            .pool_max_idle_per_host(0)
            .no_proxy()
            .build()
            .expect("an HTTP client");
        Client {
            addr,
            base: base_url(addr),
            timeout: DEFAULT_TIMEOUT,
            inner,
        }
    }

    /// A client for the server on this port of 127.0.0.1.
    pub fn local(port: u16) -> Client {
        Client::new(SocketAddr::from(([127, 0, 0, 1], port)))
    }

    /// The same client with another total timeout per request.
    pub fn with_timeout(&self, total: Duration) -> Client {
        Client {
            timeout: total,
            ..self.clone()
        }
    }

    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// `method path` with `body`; the transport's error (refused, timed out, ...) if no whole answer came.
    pub fn try_send(&self, method: Method, path: &str, body: Body) -> reqwest::Result<Response> {
        let mut request = self
            .inner
            .request(method, format!("{}{path}", self.base))
            .timeout(self.timeout);
        request = match body {
            Body::Empty => request,
            Body::Json(v) => request.json(&v),
            Body::Raw { content_type, bytes } => {
                request.header(reqwest::header::CONTENT_TYPE, content_type).body(bytes)
            }
        };
        let answer = request.send()?;
        let status = answer.status().as_u16();
        let headers = answer.headers().clone();
        let body = answer.bytes()?.to_vec();
        Ok(Response { status, headers, body })
    }

    /// [`Client::try_send`]; panics on a transport error.
    pub fn send(&self, method: Method, path: &str, body: Body) -> Response {
        let what = format!("{method} {}{path}", self.base);
        self.try_send(method, path, body)
            .unwrap_or_else(|e| panic!("{what}: {e:?}"))
    }

    pub fn get(&self, path: &str) -> Response {
        self.send(Method::GET, path, Body::Empty)
    }

    pub fn delete(&self, path: &str) -> Response {
        self.send(Method::DELETE, path, Body::Empty)
    }

    /// POSTs JSON text as written (it need not parse).
    pub fn post_json(&self, path: &str, json: &str) -> Response {
        self.send(Method::POST, path, Body::json_text(json))
    }

    /// POSTs `bytes` with this `Content-Type`.
    pub fn post(&self, path: &str, content_type: &str, bytes: impl Into<Vec<u8>>) -> Response {
        self.send(Method::POST, path, Body::raw(content_type, bytes))
    }
}

/// [`Client`] for async tests, on the runtime that awaits it. Cheap to clone, to move into spawned tasks.
#[derive(Clone, Debug)]
pub struct AsyncClient {
    addr: SocketAddr,
    base: String,
    timeout: Duration,
    inner: reqwest::Client,
}

impl AsyncClient {
    /// A client for `addr` with the [`DEFAULT_TIMEOUT`].
    pub fn new(addr: SocketAddr) -> AsyncClient {
        let inner = reqwest::Client::builder()
            .connect_timeout(CONNECT_TIMEOUT)
            .timeout(DEFAULT_TIMEOUT)
            .pool_max_idle_per_host(0)
            .no_proxy()
            .build()
            .expect("an HTTP client");
        AsyncClient {
            addr,
            base: base_url(addr),
            timeout: DEFAULT_TIMEOUT,
            inner,
        }
    }

    /// The same client with another total timeout per request.
    pub fn with_timeout(&self, total: Duration) -> AsyncClient {
        AsyncClient {
            timeout: total,
            ..self.clone()
        }
    }

    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// `method path` with `body`; the transport's error (refused, timed out, ...) if no whole answer came. A request
    /// dropped or timed out before its answer closes its connection.
    pub async fn try_send(&self, method: Method, path: &str, body: Body) -> reqwest::Result<Response> {
        let mut request = self
            .inner
            .request(method, format!("{}{path}", self.base))
            .timeout(self.timeout);
        request = match body {
            Body::Empty => request,
            Body::Json(v) => request.json(&v),
            Body::Raw { content_type, bytes } => {
                request.header(reqwest::header::CONTENT_TYPE, content_type).body(bytes)
            }
        };
        let answer = request.send().await?;
        let status = answer.status().as_u16();
        let headers = answer.headers().clone();
        let body = answer.bytes().await?.to_vec();
        Ok(Response { status, headers, body })
    }

    /// [`AsyncClient::try_send`]; panics on a transport error.
    pub async fn send(&self, method: Method, path: &str, body: Body) -> Response {
        let what = format!("{method} {}{path}", self.base);
        self.try_send(method, path, body)
            .await
            .unwrap_or_else(|e| panic!("{what}: {e:?}"))
    }

    pub async fn get(&self, path: &str) -> Response {
        self.send(Method::GET, path, Body::Empty).await
    }

    pub async fn delete(&self, path: &str) -> Response {
        self.send(Method::DELETE, path, Body::Empty).await
    }

    /// POSTs JSON text as written (it need not parse).
    pub async fn post_json(&self, path: &str, json: &str) -> Response {
        self.send(Method::POST, path, Body::json_text(json)).await
    }

    /// POSTs `bytes` with this `Content-Type`.
    pub async fn post(&self, path: &str, content_type: &str, bytes: impl Into<Vec<u8>>) -> Response {
        self.send(Method::POST, path, Body::raw(content_type, bytes)).await
    }
}
