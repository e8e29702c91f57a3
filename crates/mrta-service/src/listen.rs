//! Accepting and keeping connections, the same on both ports (REST and gRPC are served by one
//! loop), all of it before authentication, so that no peer can lock the others out:
//! - at most limits.connections open per port (past it, new ones wait in the kernel's backlog
//!   instead of taking memory and file descriptors), and at most limits.connections_per_peer
//!   from one address (past it, a new one is closed at once);
//! - a new connection's first request (its TLS handshake, HTTP/2 preface and first frame, or
//!   HTTP/1 headers) within limits.header_timeout_ms, and HTTP/1 headers within it every time;
//! - a connection with no request in flight for limits.idle_timeout_ms closed, and HTTP/2 peers
//!   pinged so that a dead one under a long stream is found;
//! - at shutdown, idle connections closed at once, busy ones finishing their requests (the
//!   server bounds how long).

use std::collections::HashMap;
use std::net::{IpAddr, SocketAddr};
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use axum::extract::ConnectInfo;
use http_body_util::BodyExt;
use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore, watch};
use tower::ServiceExt;

use crate::Limits;

/// One port's cap on open connections, in all and per peer address, and how many are open
/// (the acceptor takes a permit before it waits for the next connection, so the permits alone
/// would count one more).
#[derive(Clone)]
pub struct Cap {
    permits: Arc<Semaphore>,
    open: Arc<AtomicUsize>,
    peers: Arc<Mutex<HashMap<IpAddr, usize>>>,
    per_peer: usize,
    /// Connections closed at once because their peer had its share open.
    refused: Arc<AtomicU64>,
}

impl Cap {
    pub fn new(limit: usize, per_peer: usize) -> Self {
        Self {
            permits: Arc::new(Semaphore::new(limit.max(1))),
            open: Arc::default(),
            peers: Arc::default(),
            per_peer: per_peer.max(1),
            refused: Arc::default(),
        }
    }

    /// Counts a connection from `peer`, unless it has its share open already.
    fn admit(&self, peer: IpAddr) -> Option<Counted> {
        let mut peers = self.peers.lock().unwrap_or_else(|e| e.into_inner());
        let n = peers.entry(peer).or_default();
        if *n >= self.per_peer {
            self.refused.fetch_add(1, Ordering::Relaxed);
            return None;
        }
        *n += 1;
        self.open.fetch_add(1, Ordering::Relaxed);
        Some(Counted { cap: self.clone(), peer })
    }
}

/// The open-connection caps of both ports.
pub struct Connections {
    pub http: Cap,
    pub grpc: Cap,
}

impl Connections {
    pub fn new(limits: &Limits) -> Self {
        let cap = || Cap::new(limits.connections, limits.connections_per_peer);
        Self { http: cap(), grpc: cap() }
    }

    /// Connections open now: REST's, gRPC's.
    pub fn open(&self) -> (usize, usize) {
        (self.http.open.load(Ordering::Relaxed), self.grpc.open.load(Ordering::Relaxed))
    }

    /// Connections closed at once because their peer had its share open: REST's, gRPC's.
    pub fn refused(&self) -> (u64, u64) {
        (self.http.refused.load(Ordering::Relaxed), self.grpc.refused.load(Ordering::Relaxed))
    }
}

/// An open connection, counted (in all and for its peer) while it lives.
struct Counted {
    cap: Cap,
    peer: IpAddr,
}

impl Drop for Counted {
    fn drop(&mut self) {
        self.cap.open.fetch_sub(1, Ordering::Relaxed);
        let mut peers = self.cap.peers.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(n) = peers.get_mut(&self.peer) {
            *n -= 1;
            if *n == 0 {
                peers.remove(&self.peer);
            }
        }
    }
}

/// A connection that holds one of the open-connection permits while it lives.
struct Capped<T> {
    io: T,
    _permit: OwnedSemaphorePermit,
    _open: Counted,
}

impl<T: AsyncRead + Unpin> AsyncRead for Capped<T> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.io).poll_read(cx, buf)
    }
}

impl<T: AsyncWrite + Unpin> AsyncWrite for Capped<T> {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<std::io::Result<usize>> {
        Pin::new(&mut self.io).poll_write(cx, buf)
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.io).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.io).poll_shutdown(cx)
    }
}

/// The next connection once a permit is free, from a peer under its share.
async fn accept(listener: &TcpListener, cap: &Cap) -> (Capped<TcpStream>, SocketAddr) {
    let permit = cap.permits.clone().acquire_owned().await.expect("the connection cap is never closed");
    loop {
        match listener.accept().await {
            Ok((io, addr)) => {
                // dropped at once: closed before it costs more than the accept
                let Some(counted) = cap.admit(addr.ip()) else { continue };
                let _ = io.set_nodelay(true);
                return (Capped { io, _permit: permit, _open: counted }, addr);
            }
            // out of file descriptors, a reset before accept: wait a moment, go on
            Err(e) => {
                tracing::debug!(error = %e, "accept failed");
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
    }
}

/// Limits on one connection's time.
#[derive(Clone, Copy)]
pub struct Timeouts {
    /// For the first request to begin (TLS handshake included), and for HTTP/1 headers.
    pub first_request: Duration,
    /// With no request in flight.
    pub idle: Duration,
}

impl Timeouts {
    pub fn new(limits: &Limits) -> Self {
        Self { first_request: limits.header_timeout(), idle: limits.idle_timeout() }
    }
}

/// A connection's requests: how many are in flight (until their response bodies end, so a
/// stream counts for as long as it is open), how many began, and when the last one ended.
struct Activity {
    opened: Instant,
    in_flight: AtomicUsize,
    began: AtomicU64,
    /// Milliseconds from `opened` to the end of the last request.
    last_ms: AtomicU64,
}

/// A request in flight on its connection, until dropped with its response body.
struct Busy(Arc<Activity>);

impl Drop for Busy {
    fn drop(&mut self) {
        let a = &self.0;
        a.last_ms.store(a.opened.elapsed().as_millis() as u64, Ordering::Relaxed);
        a.in_flight.fetch_sub(1, Ordering::Relaxed);
    }
}

impl Activity {
    fn new() -> Arc<Self> {
        Arc::new(Self { opened: Instant::now(), in_flight: 0.into(), began: 0.into(), last_ms: 0.into() })
    }

    fn begin(self: &Arc<Self>) -> Busy {
        self.in_flight.fetch_add(1, Ordering::Relaxed);
        self.began.fetch_add(1, Ordering::Relaxed);
        Busy(self.clone())
    }

    fn is_idle(&self) -> bool {
        self.in_flight.load(Ordering::Relaxed) == 0
    }

    /// Resolves once the connection has been idle for its limit: the first request's from the
    /// moment it opened, then the idle limit from its last request's end.
    async fn idle_past(&self, t: Timeouts) {
        loop {
            let limit = if self.began.load(Ordering::Relaxed) == 0 { t.first_request } else { t.idle };
            if !self.is_idle() {
                tokio::time::sleep(limit).await;
                continue;
            }
            let since = Duration::from_millis(self.last_ms.load(Ordering::Relaxed));
            let idle_for = self.opened.elapsed().saturating_sub(since);
            match limit.checked_sub(idle_for) {
                Some(left) if !left.is_zero() => tokio::time::sleep(left).await,
                _ => return,
            }
        }
    }
}

/// How long an idle connection that is being closed may take to flush its last frames
/// (HTTP/2's GOAWAY).
const CLOSE_FLUSH: Duration = Duration::from_millis(100);

/// Serves `router` on `listener` (over TLS when given) until `stopped` says so, then closes
/// idle connections at once and lets busy ones finish their requests (the caller bounds how
/// long).
pub async fn serve(
    listener: TcpListener,
    router: axum::Router,
    (cap, timeouts): (Cap, Timeouts),
    tls: Option<tokio_rustls::TlsAcceptor>,
    mut stopped: watch::Receiver<bool>,
) -> std::io::Result<()> {
    let mut builder = hyper_util::server::conn::auto::Builder::new(TokioExecutor::new());
    builder.http1().timer(TokioTimer::new()).header_read_timeout(timeouts.first_request);
    // a dead peer under a long stream (a fleet's event stream) is found by its missing pong
    (builder.http2().timer(TokioTimer::new()))
        .keep_alive_interval(Some(Duration::from_secs(30)))
        .keep_alive_timeout(Duration::from_secs(20));
    let builder = Arc::new(builder);
    let mut connections = tokio::task::JoinSet::new();
    loop {
        let (io, addr) = tokio::select! {
            accepted = accept(&listener, &cap) => accepted,
            _ = stopped.wait_for(|&s| s) => break,
        };
        let (builder, tls, stopped, router) = (builder.clone(), tls.clone(), stopped.clone(), router.clone());
        connections.spawn(async move {
            let ended = match tls {
                None => connection(io, addr, router, &builder, timeouts, stopped).await,
                // the handshake is part of the first request's time
                Some(tls) => match tokio::time::timeout(timeouts.first_request, tls.accept(io)).await {
                    Ok(Ok(io)) => connection(io, addr, router, &builder, timeouts, stopped).await,
                    Ok(Err(e)) => Err(e.into()),
                    Err(_) => Err("the TLS handshake took too long (limits.header_timeout_ms)".into()),
                },
            };
            if let Err(e) = ended {
                tracing::debug!(error = %e, "connection ended");
            }
        });
        // finished connections' results, so the set holds only live ones
        while connections.try_join_next().is_some() {}
    }
    drop(listener);
    while connections.join_next().await.is_some() {}
    Ok(())
}

type BoxError = Box<dyn std::error::Error + Send + Sync>;

/// One connection, until it ends, idles past its limit, or the server stops.
async fn connection<I>(
    io: I,
    addr: SocketAddr,
    router: axum::Router,
    builder: &hyper_util::server::conn::auto::Builder<TokioExecutor>,
    timeouts: Timeouts,
    mut stopped: watch::Receiver<bool>,
) -> Result<(), BoxError>
where
    I: AsyncRead + AsyncWrite + Unpin + Send + 'static,
{
    let activity = Activity::new();
    let requests = activity.clone();
    let service = hyper::service::service_fn(move |mut req: hyper::Request<hyper::body::Incoming>| {
        // the peer's address, for `/metrics` on loopback
        req.extensions_mut().insert(ConnectInfo(addr));
        let busy = requests.begin();
        let call = router.clone().oneshot(req.map(axum::body::Body::new));
        async move {
            let response = call.await?;
            // in flight until its body is sent (or dropped)
            Ok::<_, std::convert::Infallible>(response.map(|body| {
                axum::body::Body::new(body.map_frame(move |frame| {
                    let _ = &busy;
                    frame
                }))
            }))
        }
    });
    let conn = builder.serve_connection_with_upgrades(TokioIo::new(io), service);
    tokio::pin!(conn);
    tokio::select! {
        ended = conn.as_mut() => return ended,
        () = activity.idle_past(timeouts) => {}
        _ = stopped.wait_for(|&s| s) => {}
    }
    conn.as_mut().graceful_shutdown();
    // requests in flight finish; an idle connection only flushes its goodbye
    let idle_a_moment = async {
        tokio::time::sleep(CLOSE_FLUSH).await;
        while !activity.is_idle() {
            tokio::time::sleep(CLOSE_FLUSH).await;
        }
    };
    tokio::select! {
        ended = conn.as_mut() => ended,
        () = idle_a_moment => Ok(()),
    }
}
