//! The listening side: REST and gRPC on their sockets until shutdown, then a bounded drain.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;

use crate::{App, grpc, http, listen};

/// How long past the drain time cancelled work may take to answer before the server returns.
const CANCEL_GRACE: Duration = Duration::from_millis(500);

/// The sockets a server listens on.
pub struct Listeners {
    pub http: TcpListener,
    pub grpc: Option<TcpListener>,
    /// `/metrics` and the probes, open (`metrics_http`).
    pub metrics: Option<TcpListener>,
}

impl Listeners {
    /// Binds the addresses of `config`; an error names the flag whose address failed.
    pub async fn bind(config: &crate::ServiceConfig) -> Result<Self, String> {
        async fn bind(flag: &str, addr: SocketAddr) -> Result<TcpListener, String> {
            TcpListener::bind(addr).await.map_err(|e| format!("{flag} {addr}: cannot listen: {e}"))
        }
        let http = bind("--http", config.http).await?;
        let grpc = match config.grpc {
            Some(a) => Some(bind("--grpc", a).await?),
            None => None,
        };
        let metrics = match config.metrics_http {
            Some(a) => Some(bind("--metrics-http", a).await?),
            None => None,
        };
        Ok(Self { http, grpc, metrics })
    }

    /// Where each listens, for the log (port 0 in the config means any free port): `http`,
    /// `grpc` and `metrics`, "off" for none.
    pub fn addresses(&self) -> [String; 3] {
        let bound = |l: Option<&TcpListener>| {
            l.and_then(|l| l.local_addr().ok()).map_or_else(|| "off".to_string(), |a| a.to_string())
        };
        [bound(Some(&self.http)), bound(self.grpc.as_ref()), bound(self.metrics.as_ref())]
    }
}

/// Serves `app` over REST on `http`, when given over gRPC on `grpc` and its metrics and probes
/// on `metrics`, until `shutdown` resolves; then both stop accepting, idle connections close, open gRPC streams end with
/// UNAVAILABLE once the event in hand is answered, and what is in flight drains for at most
/// `shutdown_grace_s`. Past it, every job still running is cancelled (its request answered
/// with a timeout), and the server returns within [`CANCEL_GRACE`] more.
pub async fn serve(
    Listeners { http, grpc, metrics }: Listeners,
    app: Arc<App>,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let (stop, stopped) = tokio::sync::watch::channel(false);
    let watched = app.clone();
    tokio::spawn(async move {
        shutdown.await;
        // viewers' streams never end by themselves
        watched.watchers.stop();
        let _ = stop.send(true);
    });
    let grace = Duration::from_secs(app.config.shutdown_grace_s);
    let drained = {
        let mut stopped = stopped.clone();
        async move {
            let _ = stopped.wait_for(|&s| s).await;
            tokio::time::sleep(grace).await;
        }
    };
    let timeouts = listen::Timeouts::new(&app.config.limits);
    let tls = app.tls.as_ref().map(|t| t.acceptor.clone());
    let rest = listen::serve(
        http,
        http::router(app.clone()),
        (app.connections.http.clone(), timeouts),
        tls.clone(),
        stopped.clone(),
    );
    // the metrics port takes no share of the API's connections: a flood there leaves it open
    let scrape = {
        let (app, stopped) = (app.clone(), stopped.clone());
        async move {
            let Some(metrics) = metrics else { return Ok(()) };
            let limits = &app.config.limits;
            let cap = listen::Cap::new(limits.connections, limits.connections_per_peer);
            listen::serve(metrics, http::metrics_router(app), (cap, timeouts), None, stopped).await
        }
    };
    let servers = {
        let app = app.clone();
        async move {
            let grpc = async {
                let Some(grpc) = grpc else { return Ok(()) };
                let router =
                    grpc::router(app.clone(), stopped.clone()).await.map_err(std::io::Error::other)?;
                listen::serve(grpc, router, (app.connections.grpc.clone(), timeouts), tls, stopped).await
            };
            let (a, b, c) = tokio::join!(rest, grpc, scrape);
            a.and(b).and(c)
        }
    };
    tokio::pin!(servers);
    tokio::select! {
        done = &mut servers => return done,
        () = drained => {}
    }
    tracing::warn!(
        grace_s = grace.as_secs(),
        "the drain time is over with requests in flight; cancelling them"
    );
    app.exec.cancel_all();
    match tokio::time::timeout(CANCEL_GRACE, servers).await {
        Ok(done) => done,
        Err(_) => {
            tracing::warn!("connections still open after the cancelled work; exiting");
            Ok(())
        }
    }
}
