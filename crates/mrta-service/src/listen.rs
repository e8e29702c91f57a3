//! Accepting connections for both transports: at most limits.connections open at once (past
//! it, new ones wait in the kernel's backlog instead of taking memory and file descriptors),
//! and, for REST, HTTP/1 request headers (and a TLS handshake) within
//! limits.header_timeout_ms, so a client that opens connections and sends nothing holds none
//! for long.

use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::task::{Context, Poll};
use std::time::Duration;

use axum::extract::ConnectInfo;
use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore, watch};
use tower::ServiceExt;

/// One transport's cap on open connections, and how many are open (the acceptor takes a
/// permit before it waits for the next connection, so the permits alone would count one more).
#[derive(Clone)]
pub struct Cap {
    permits: Arc<Semaphore>,
    open: Arc<AtomicUsize>,
}

impl Cap {
    fn new(limit: usize) -> Self {
        Self { permits: Arc::new(Semaphore::new(limit.max(1))), open: Arc::default() }
    }
}

/// The open-connection caps of both transports (limits.connections each).
pub struct Connections {
    pub http: Cap,
    pub grpc: Cap,
}

impl Connections {
    pub fn new(limit: usize) -> Self {
        Self { http: Cap::new(limit), grpc: Cap::new(limit) }
    }

    /// Connections open now: REST's, gRPC's.
    pub fn open(&self) -> (usize, usize) {
        (self.http.open.load(Ordering::Relaxed), self.grpc.open.load(Ordering::Relaxed))
    }
}

/// An open connection, counted while it lives.
struct Counted(Arc<AtomicUsize>);

impl Drop for Counted {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
}

/// A connection that holds one of the open-connection permits while it lives.
pub struct Capped<T> {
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

impl<T: tonic::transport::server::Connected> tonic::transport::server::Connected for Capped<T> {
    type ConnectInfo = T::ConnectInfo;
    fn connect_info(&self) -> Self::ConnectInfo {
        self.io.connect_info()
    }
}

/// The next connection once a permit is free.
async fn accept(listener: &TcpListener, cap: &Cap) -> (Capped<TcpStream>, SocketAddr) {
    let permit = cap.permits.clone().acquire_owned().await.expect("the connection cap is never closed");
    loop {
        match listener.accept().await {
            Ok((io, addr)) => {
                let _ = io.set_nodelay(true);
                cap.open.fetch_add(1, Ordering::Relaxed);
                return (Capped { io, _permit: permit, _open: Counted(cap.open.clone()) }, addr);
            }
            // out of file descriptors, a reset before accept: wait a moment, go on
            Err(e) => {
                tracing::debug!(error = %e, "accept failed");
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
    }
}

/// gRPC's incoming connections, capped like REST's.
pub fn incoming(
    listener: TcpListener,
    cap: Cap,
) -> tokio_stream::wrappers::ReceiverStream<std::io::Result<Capped<TcpStream>>> {
    let (tx, rx) = tokio::sync::mpsc::channel(1);
    tokio::spawn(async move {
        loop {
            let (io, _) = tokio::select! {
                accepted = accept(&listener, &cap) => accepted,
                () = tx.closed() => return,
            };
            if tx.send(Ok(io)).await.is_err() {
                return;
            }
        }
    });
    tokio_stream::wrappers::ReceiverStream::new(rx)
}

/// Serves `router` on `listener` (over TLS when given) until `stopped` says so, then lets open
/// connections finish their requests (the caller bounds how long).
pub async fn serve_http(
    listener: TcpListener,
    router: axum::Router,
    (cap, header_timeout): (Cap, Duration),
    tls: Option<tokio_rustls::TlsAcceptor>,
    mut stopped: watch::Receiver<bool>,
) -> std::io::Result<()> {
    let graceful = hyper_util::server::graceful::GracefulShutdown::new();
    let mut builder = hyper_util::server::conn::auto::Builder::new(TokioExecutor::new());
    builder.http1().timer(TokioTimer::new()).header_read_timeout(header_timeout);
    builder.http2().timer(TokioTimer::new());
    let builder = Arc::new(builder);
    loop {
        let (io, addr) = tokio::select! {
            accepted = accept(&listener, &cap) => accepted,
            _ = stopped.wait_for(|&s| s) => break,
        };
        let router = router.clone();
        // the peer's address, for `/metrics` on loopback
        let service = hyper::service::service_fn(move |mut req: hyper::Request<hyper::body::Incoming>| {
            req.extensions_mut().insert(ConnectInfo(addr));
            router.clone().oneshot(req.map(axum::body::Body::new))
        });
        let (builder, watcher, tls) = (builder.clone(), graceful.watcher(), tls.clone());
        tokio::spawn(async move {
            let served = match tls {
                None => {
                    watcher
                        .watch(builder.serve_connection_with_upgrades(TokioIo::new(io), service).into_owned())
                        .await
                }
                // the handshake has the headers' time limit
                Some(tls) => match tokio::time::timeout(header_timeout, tls.accept(io)).await {
                    Ok(Ok(io)) => {
                        let conn =
                            builder.serve_connection_with_upgrades(TokioIo::new(io), service).into_owned();
                        watcher.watch(conn).await
                    }
                    Ok(Err(e)) => Err(e.into()),
                    Err(_) => Err("the TLS handshake took too long (limits.header_timeout_ms)".into()),
                },
            };
            if let Err(e) = served {
                tracing::debug!(error = %e, "connection ended");
            }
        });
    }
    drop(listener);
    graceful.shutdown().await;
    Ok(())
}
