//! Serving the router over TCP with the connection limits `axum::serve` lacks (it runs hyper without a timer, so a
//! request head that never ends holds its connection forever): a header-read timeout, an idle timeout, a cap on open
//! connections and a deadline for graceful shutdown ([`ConnectionLimits`]).
//!
//! Each connection is hyper's HTTP/1.1 connection over the socket, watched by a small state machine fed from the
//! socket's reads and writes and from the requests the router is called with:
//!
//! - waiting for a head (from the accept for the first request, from the first byte for later ones): closed after
//!   `header_read_timeout`;
//! - idle between requests, or sending a response the client does not read: closed after `idle_timeout` without
//!   progress;
//! - handling a request (the router has it, body included): not timed here; the request timeouts of the router's
//!   layers bound it.
//!
//! Connections beyond `max_connections` are not accepted: they wait in the listen backlog until one closes.

use crate::config::ConnectionLimits;
use axum::body::Body;
use axum::extract::Request;
use axum::response::Response;
use axum::Router;
use hyper::body::{Body as HttpBody, Frame, Incoming, SizeHint};
use hyper_util::rt::TokioIo;
use std::convert::Infallible;
use std::future::Future;
use std::io;
use std::net::SocketAddr;
use std::pin::{pin, Pin};
use std::sync::{Arc, Mutex, MutexGuard};
use std::task::{Context, Poll};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{watch, Semaphore};
use tokio::task::JoinSet;
use tokio::time::Instant;
use tower::ServiceExt;

/// Serves `router` on `listener` until `shutdown` resolves; then stops accepting, lets requests in flight finish
/// for up to `limits.shutdown_timeout`, closes whatever connections are left and returns.
pub async fn serve(
    listener: TcpListener,
    router: Router,
    limits: ConnectionLimits,
    shutdown: impl Future<Output = ()>,
) -> io::Result<()> {
    let permits = Arc::new(Semaphore::new(limits.max_connections.max(1)));
    let (stop_tx, stop_rx) = watch::channel(false);
    let mut connections = JoinSet::new();
    let mut shutdown = pin!(shutdown);
    let mut permit = None;
    loop {
        tokio::select! {
            biased;
            () = &mut shutdown => break,
            Some(done) = connections.join_next(), if !connections.is_empty() => {
                if let Err(e) = done {
                    tracing::error!("connection task failed: {e}");
                }
            }
            p = permits.clone().acquire_owned(), if permit.is_none() => match p {
                Ok(p) => permit = Some(p),
                // The semaphore is never closed.
                Err(_) => break,
            },
            accepted = listener.accept(), if permit.is_some() => match accepted {
                Ok((stream, peer)) => {
                    let held = permit.take();
                    let (router, stop) = (router.clone(), stop_rx.clone());
                    connections.spawn(async move {
                        serve_connection(stream, peer, router, limits, stop).await;
                        drop(held);
                    });
                }
                Err(e) if is_connection_error(&e) => {}
                Err(e) => {
                    // Out of file descriptors or similar: back off instead of spinning on accept.
                    tracing::error!("accept failed: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            },
        }
    }
    drop(listener);
    let open = connections.len();
    tracing::info!(
        connections = open,
        timeout_s = limits.shutdown_timeout.as_secs_f64(),
        "no longer accepting; waiting for requests in flight"
    );
    let _ = stop_tx.send(true);
    let drained = tokio::time::timeout(limits.shutdown_timeout, async {
        while connections.join_next().await.is_some() {}
    })
    .await;
    if drained.is_err() {
        tracing::warn!(
            connections = connections.len(),
            "shutdown timeout: closing the connections still open"
        );
        connections.shutdown().await;
    }
    Ok(())
}

fn is_connection_error(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::ConnectionRefused | io::ErrorKind::ConnectionAborted | io::ErrorKind::ConnectionReset
    )
}

async fn serve_connection(
    stream: TcpStream,
    peer: SocketAddr,
    router: Router,
    limits: ConnectionLimits,
    mut stop: watch::Receiver<bool>,
) {
    let _ = stream.set_nodelay(true);
    let phase = Arc::new(Activity::new(Instant::now()));
    let io = TokioIo::new(Watched {
        inner: stream,
        activity: phase.clone(),
    });
    let activity = phase.clone();
    let service = hyper::service::service_fn(move |req: Request<Incoming>| {
        let (router, activity) = (router.clone(), activity.clone());
        async move {
            let guard = activity.handling();
            let response = router.oneshot(req.map(Body::new)).await?;
            guard.sending();
            Ok::<Response, Infallible>(response.map(|b| {
                Body::new(Tracked {
                    inner: b,
                    _guard: guard,
                })
            }))
        }
    });
    let mut builder = hyper::server::conn::http1::Builder::new();
    // hyper's own header timer restarts right after each response, which would make it the idle timeout as well;
    // the ticks below time heads and idle periods apart.
    builder.header_read_timeout(Option::<Duration>::None);
    let conn = builder.serve_connection(io, service);
    let mut conn = pin!(conn);
    let tick = (limits.header_read_timeout.min(limits.idle_timeout) / 4)
        .clamp(Duration::from_millis(10), Duration::from_secs(1));
    let mut ticks = tokio::time::interval(tick);
    ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut stopping = false;
    loop {
        tokio::select! {
            done = conn.as_mut() => {
                if let Err(e) = done {
                    tracing::debug!(%peer, "connection ended: {e}");
                }
                break;
            }
            _ = ticks.tick() => {
                if let Some(reason) = phase.expired(Instant::now(), &limits) {
                    tracing::debug!(%peer, reason, "closing connection");
                    break;
                }
            }
            _ = stop.changed(), if !stopping => {
                // Finish the request in flight, if any, then close; an idle connection closes at once.
                stopping = true;
                conn.as_mut().graceful_shutdown();
            }
        }
    }
}

/// Where a connection is, as far as its timeouts go.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// Part of a request head may have arrived, since this instant.
    Head(Instant),
    /// Between requests since this instant, nothing received.
    Idle(Instant),
    /// The router has the request.
    Handling,
    /// The response is being written; the last progress was at this instant.
    Sending(Instant),
}

/// One connection's [`Phase`], shared by its socket, its requests and its watch.
#[derive(Debug)]
struct Activity(Mutex<Phase>);

impl Activity {
    fn new(accepted: Instant) -> Self {
        // The first request's head is timed from the accept: a connection that sends nothing is a stalled head.
        Activity(Mutex::new(Phase::Head(accepted)))
    }

    fn lock(&self) -> MutexGuard<'_, Phase> {
        // A phase is a plain value; a panic elsewhere cannot leave it half-written.
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn read_some(&self) {
        let mut phase = self.lock();
        if let Phase::Idle(_) = *phase {
            *phase = Phase::Head(Instant::now());
        }
    }

    fn wrote_some(&self) {
        let mut phase = self.lock();
        if let Phase::Sending(_) = *phase {
            *phase = Phase::Sending(Instant::now());
        }
    }

    /// The router has a request, until the returned guard's response body is dropped (sent or abandoned).
    fn handling(self: &Arc<Self>) -> RequestGuard {
        *self.lock() = Phase::Handling;
        RequestGuard(self.clone())
    }

    /// Why the connection should be closed now, if it should.
    fn expired(&self, now: Instant, limits: &ConnectionLimits) -> Option<&'static str> {
        match *self.lock() {
            Phase::Head(since) if now.duration_since(since) >= limits.header_read_timeout => {
                Some("header read timeout")
            }
            Phase::Idle(since) if now.duration_since(since) >= limits.idle_timeout => Some("idle timeout"),
            Phase::Sending(since) if now.duration_since(since) >= limits.idle_timeout => {
                Some("response not read within the idle timeout")
            }
            _ => None,
        }
    }
}

/// Marks the connection idle when dropped with the response body.
struct RequestGuard(Arc<Activity>);

impl RequestGuard {
    fn sending(&self) {
        *self.0.lock() = Phase::Sending(Instant::now());
    }
}

impl Drop for RequestGuard {
    fn drop(&mut self) {
        *self.0.lock() = Phase::Idle(Instant::now());
    }
}

/// A response body that holds its request's [`RequestGuard`].
struct Tracked {
    inner: Body,
    _guard: RequestGuard,
}

impl HttpBody for Tracked {
    type Data = axum::body::Bytes;
    type Error = axum::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Self::Data>, Self::Error>>> {
        Pin::new(&mut self.inner).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

/// The socket, reporting reads and writes to the connection's [`Activity`].
struct Watched {
    inner: TcpStream,
    activity: Arc<Activity>,
}

impl AsyncRead for Watched {
    fn poll_read(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &mut ReadBuf<'_>) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        let result = Pin::new(&mut self.inner).poll_read(cx, buf);
        if matches!(result, Poll::Ready(Ok(()))) && buf.filled().len() > before {
            self.activity.read_some();
        }
        result
    }
}

impl AsyncWrite for Watched {
    fn poll_write(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &[u8]) -> Poll<io::Result<usize>> {
        let result = Pin::new(&mut self.inner).poll_write(cx, buf);
        if matches!(result, Poll::Ready(Ok(n)) if n > 0) {
            self.activity.wrote_some();
        }
        result
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        let result = Pin::new(&mut self.inner).poll_write_vectored(cx, bufs);
        if matches!(result, Poll::Ready(Ok(n)) if n > 0) {
            self.activity.wrote_some();
        }
        result
    }

    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

#[cfg(test)]
mod tests;
