//! The listening side: REST and gRPC on their sockets until shutdown, then a bounded drain.

use std::sync::Arc;
use std::time::Duration;

use crate::{App, grpc, http, listen};

/// How long past the drain time cancelled work may take to answer before the server returns.
const CANCEL_GRACE: Duration = Duration::from_millis(500);

/// Serves `app` over REST on `http` and, when given, over gRPC on `grpc`, until `shutdown`
/// resolves; then both stop accepting, idle connections close, open gRPC streams end with
/// UNAVAILABLE once the event in hand is answered, and what is in flight drains for at most
/// `shutdown_grace_s`. Past it, every job still running is cancelled (its request answered
/// with a timeout), and the server returns within [`CANCEL_GRACE`] more.
pub async fn serve(
    http: tokio::net::TcpListener,
    grpc: Option<tokio::net::TcpListener>,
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
    let servers = {
        let app = app.clone();
        async move {
            let Some(grpc) = grpc else { return rest.await };
            let routes = grpc::routes(app.clone(), stopped.clone()).await.map_err(std::io::Error::other)?;
            let router = routes.prepare().into_axum_router().layer(grpc::trace_layer());
            let grpc = listen::serve(grpc, router, (app.connections.grpc.clone(), timeouts), tls, stopped);
            let (a, b) = tokio::join!(rest, grpc);
            a.and(b)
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
