//! The connection limits over real sockets on 127.0.0.1:0.

use super::serve;
use crate::app;
use crate::config::ConnectionLimits;
use crate::service::backend::RenderBackends;
use crate::service::testing::{state_with, test_limits, test_state, GatedBackend};
use std::net::SocketAddr;
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

const HEALTH: &[u8] = b"GET /health HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n";

/// Serves `router` with `limits` until the returned sender fires (or is dropped).
async fn start(
    router: axum::Router,
    limits: ConnectionLimits,
) -> (SocketAddr, oneshot::Sender<()>, JoinHandle<std::io::Result<()>>) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop_tx, stop_rx) = oneshot::channel::<()>();
    let server = tokio::spawn(serve(listener, router, limits, async {
        let _ = stop_rx.await;
    }));
    (addr, stop_tx, server)
}

fn limits(header_ms: u64, idle_ms: u64) -> ConnectionLimits {
    ConnectionLimits {
        header_read_timeout: Duration::from_millis(header_ms),
        idle_timeout: Duration::from_millis(idle_ms),
        ..ConnectionLimits::default()
    }
}

/// Reads until the server closes the connection; `None` if it is still open after `within`.
async fn read_until_closed(s: &mut TcpStream, within: Duration) -> Option<Vec<u8>> {
    let mut buf = Vec::new();
    match tokio::time::timeout(within, s.read_to_end(&mut buf)).await {
        Ok(Ok(_)) => Some(buf),
        // A reset is closed too.
        Ok(Err(_)) => Some(buf),
        Err(_) => None,
    }
}

/// Whether the connection is still open and silent for `d`.
async fn open_for(s: &mut TcpStream, d: Duration) -> bool {
    let mut byte = [0u8; 1];
    tokio::time::timeout(d, s.read(&mut byte)).await.is_err()
}

fn status(response: &[u8]) -> u16 {
    String::from_utf8_lossy(response)
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0)
}

/// Reads one keep-alive response (headers and a Content-Length body) without waiting for the connection to close.
async fn read_response(s: &mut TcpStream) -> Vec<u8> {
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    loop {
        let n = tokio::time::timeout(Duration::from_secs(5), s.read(&mut chunk))
            .await
            .expect("a response in time")
            .expect("read");
        assert!(
            n > 0,
            "closed before a whole response: {:?}",
            String::from_utf8_lossy(&buf)
        );
        buf.extend_from_slice(&chunk[..n]);
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let head = String::from_utf8_lossy(&buf[..end]).to_ascii_lowercase();
            let len: usize = head
                .lines()
                .find_map(|l| l.strip_prefix("content-length:"))
                .and_then(|v| v.trim().parse().ok())
                .expect("content-length");
            if buf.len() >= end + 4 + len {
                return buf;
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_request_head_is_closed_after_the_header_timeout() {
    let (addr, _stop, _server) = start(app(test_state()), limits(300, 10_000)).await;

    // Half a request line, then nothing: closed at the header timeout, not held.
    let started = Instant::now();
    let mut half = TcpStream::connect(addr).await.unwrap();
    half.write_all(b"GET /health HT").await.unwrap();
    let reply = read_until_closed(&mut half, Duration::from_secs(5)).await;
    assert!(reply.is_some(), "a half-sent request line was still open after 5 s");
    let elapsed = started.elapsed();
    assert!(elapsed >= Duration::from_millis(250), "closed too early: {elapsed:?}");

    // A connection that sends nothing at all is a stalled head too.
    let mut silent = TcpStream::connect(addr).await.unwrap();
    assert!(read_until_closed(&mut silent, Duration::from_secs(5)).await.is_some());

    // Trickling the head a byte at a time does not extend the deadline.
    let started = Instant::now();
    let mut trickle = TcpStream::connect(addr).await.unwrap();
    let mut closed = false;
    for b in
        b"GET /health HTTP/1.1\r\nHost: localhost\r\nX-Slow: aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa"
    {
        if trickle.write_all(&[*b]).await.is_err() || !open_for(&mut trickle, Duration::from_millis(50)).await {
            closed = true;
            break;
        }
    }
    assert!(closed, "a trickled head was still open after {:?}", started.elapsed());
    assert!(started.elapsed() < Duration::from_secs(3), "{:?}", started.elapsed());

    // A whole request is still answered.
    let mut ok = TcpStream::connect(addr).await.unwrap();
    ok.write_all(HEALTH).await.unwrap();
    let reply = read_until_closed(&mut ok, Duration::from_secs(5)).await.unwrap();
    assert_eq!(status(&reply), 200);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_idle_keep_alive_connection_is_closed_after_the_idle_timeout() {
    // The header timeout is shorter than the idle one: it does not apply between requests.
    let (addr, _stop, _server) = start(app(test_state()), limits(300, 1500)).await;
    let mut s = TcpStream::connect(addr).await.unwrap();
    for _ in 0..2 {
        s.write_all(b"GET /health HTTP/1.1\r\nHost: localhost\r\n\r\n")
            .await
            .unwrap();
        assert_eq!(status(&read_response(&mut s).await), 200);
    }
    let idle = Instant::now();
    assert!(
        open_for(&mut s, Duration::from_millis(700)).await,
        "an idle keep-alive connection was closed at the header timeout"
    );
    assert!(read_until_closed(&mut s, Duration::from_secs(5)).await.is_some());
    let elapsed = idle.elapsed();
    assert!(
        elapsed >= Duration::from_millis(1400) && elapsed < Duration::from_secs(4),
        "{elapsed:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_beyond_the_cap_wait_until_one_closes() {
    let (addr, _stop, _server) = start(
        app(test_state()),
        ConnectionLimits {
            max_connections: 2,
            ..limits(20_000, 20_000)
        },
    )
    .await;
    let a = TcpStream::connect(addr).await.unwrap();
    let mut b = TcpStream::connect(addr).await.unwrap();
    // B is served: the cap counts open connections, not requests.
    b.write_all(b"GET /health HTTP/1.1\r\nHost: localhost\r\n\r\n")
        .await
        .unwrap();
    assert_eq!(status(&read_response(&mut b).await), 200);

    // The third connects (the kernel's backlog) but is not served while two are open.
    let mut c = TcpStream::connect(addr).await.unwrap();
    c.write_all(HEALTH).await.unwrap();
    assert!(
        open_for(&mut c, Duration::from_millis(700)).await,
        "a connection beyond the cap was served"
    );
    drop(a);
    let reply = read_until_closed(&mut c, Duration::from_secs(5))
        .await
        .expect("served once a connection closed");
    assert_eq!(status(&reply), 200);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_finishes_requests_in_flight() {
    let (started_tx, started_rx) = mpsc::channel();
    let (release_tx, release_rx) = mpsc::channel();
    let backend = GatedBackend {
        started: started_tx,
        release: Arc::new(Mutex::new(release_rx)),
    };
    let state = state_with(
        test_limits(),
        RenderBackends {
            gpu: Some(Box::new(backend)),
            cpu: None,
        },
    );
    let (addr, stop, server) = start(app(state), limits(5_000, 5_000)).await;
    let body = r#"{"dataset":"cube","width":8,"height":8}"#;
    let request = format!(
        "POST /api/v1/render HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\nContent-Type: application/json\r\n\
         Content-Length: {}\r\n\r\n{body}",
        body.len()
    );
    let mut s = TcpStream::connect(addr).await.unwrap();
    s.write_all(request.as_bytes()).await.unwrap();
    tokio::task::spawn_blocking(move || started_rx.recv_timeout(Duration::from_secs(10)))
        .await
        .unwrap()
        .expect("the render started");
    stop.send(()).unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    // No new connections once shutdown began.
    assert!(TcpStream::connect(addr).await.is_err(), "still accepting");
    release_tx.send(()).unwrap();
    let reply = read_until_closed(&mut s, Duration::from_secs(5)).await.unwrap();
    assert_eq!(status(&reply), 200, "{}", String::from_utf8_lossy(&reply));
    tokio::time::timeout(Duration::from_secs(5), server)
        .await
        .expect("shutdown finished")
        .unwrap()
        .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_has_a_deadline_for_stalled_connections() {
    let (addr, stop, server) = start(
        app(test_state()),
        ConnectionLimits {
            shutdown_timeout: Duration::from_millis(500),
            ..limits(20_000, 20_000)
        },
    )
    .await;
    // An upload whose body stops after 10 of 100 bytes: the handler waits for the rest (the upload timeout is
    // minutes), so graceful shutdown alone would wait for it.
    let mut s = TcpStream::connect(addr).await.unwrap();
    s.write_all(
        b"POST /api/v1/datasets?name=stalled&dims=10,10,1&dtype=u8 HTTP/1.1\r\nHost: localhost\r\nContent-Type: application/octet-stream\r\n\
          Content-Length: 100\r\n\r\n0123456789",
    )
    .await
    .unwrap();
    // And a half-sent head.
    let mut half = TcpStream::connect(addr).await.unwrap();
    half.write_all(b"GET /heal").await.unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    let t0 = Instant::now();
    stop.send(()).unwrap();
    tokio::time::timeout(Duration::from_secs(5), server)
        .await
        .expect("shutdown finished within its deadline")
        .unwrap()
        .unwrap();
    let elapsed = t0.elapsed();
    assert!(elapsed >= Duration::from_millis(450), "{elapsed:?}");
    assert!(elapsed < Duration::from_secs(3), "{elapsed:?}");
    assert!(read_until_closed(&mut s, Duration::from_secs(2)).await.is_some());
    assert!(read_until_closed(&mut half, Duration::from_secs(2)).await.is_some());
}
