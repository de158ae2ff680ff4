//! `X-Request-Id`: taken from the request when it is a plain token (1 to [`MAX_LEN`] characters of
//! `A-Za-z0-9._:-`), else generated (`<process prefix>-<counter>`, unique within the process and unlikely to repeat
//! across restarts); kept in the request's extensions, so the request's log span carries it, and echoed on every
//! response, errors included.

use axum::extract::Request;
use axum::http::HeaderValue;
use axum::middleware::Next;
use axum::response::Response;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::OnceLock;

pub const HEADER: &str = "x-request-id";
/// Longest request id accepted from a client.
pub const MAX_LEN: usize = 128;

/// The request's id, in its extensions.
#[derive(Debug, Clone)]
pub struct RequestId(pub HeaderValue);

fn is_plain_token(v: &HeaderValue) -> bool {
    let b = v.as_bytes();
    !b.is_empty() && b.len() <= MAX_LEN && b.iter().all(|c| c.is_ascii_alphanumeric() || b"._:-".contains(c))
}

fn generate() -> HeaderValue {
    static PREFIX: OnceLock<String> = OnceLock::new();
    static COUNTER: AtomicU64 = AtomicU64::new(1);
    let prefix = PREFIX.get_or_init(|| {
        use std::hash::{BuildHasher, Hasher};
        // RandomState is seeded from the OS per process: a prefix that differs between runs and replicas.
        let mut h = std::collections::hash_map::RandomState::new().build_hasher();
        h.write_u32(std::process::id());
        format!("{:016x}", h.finish())
    });
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    HeaderValue::from_str(&format!("{prefix}-{n}")).unwrap_or_else(|_| HeaderValue::from_static("unknown"))
}

/// The middleware: outermost, so that the log span and every response see the id.
pub async fn request_id(mut req: Request, next: Next) -> Response {
    let id = req
        .headers()
        .get(HEADER)
        .filter(|v| is_plain_token(v))
        .cloned()
        .unwrap_or_else(generate);
    req.headers_mut().insert(HEADER, id.clone());
    req.extensions_mut().insert(RequestId(id.clone()));
    let mut resp = next.run(req).await;
    resp.headers_mut().insert(HEADER, id);
    resp
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_tokens_pass_and_others_do_not() {
        for ok in ["a", "req-1", "0f.3:x_Y-9", &"x".repeat(MAX_LEN)] {
            assert!(is_plain_token(&HeaderValue::from_str(ok).unwrap()), "{ok}");
        }
        for bad in ["", "a b", "a\tb", "<script>", "ä", &"x".repeat(MAX_LEN + 1)] {
            let v = HeaderValue::from_bytes(bad.as_bytes()).unwrap();
            assert!(!is_plain_token(&v), "{bad}");
        }
        let (a, b) = (generate(), generate());
        assert_ne!(a, b);
        assert!(is_plain_token(&a));
    }
}
