//! The listening side: REST and gRPC on their sockets until shutdown, then a bounded drain.

use std::sync::Arc;
use std::time::Duration;

use crate::{App, grpc, http, listen};

/// Serves `app` over REST on `http` and, when given, over gRPC on `grpc`, until `shutdown`
/// resolves; then both stop accepting, open gRPC streams end with UNAVAILABLE once the event in
/// hand is answered, and what is in flight drains, for at most `shutdown_grace_s`: past it the
/// server returns with whatever connections are still open.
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
    let wait = |mut rx: tokio::sync::watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|&s| s).await;
    };
    let grace = Duration::from_secs(app.config.shutdown_grace_s);
    let deadline = {
        let stopped = stopped.clone();
        async move {
            wait(stopped).await;
            tokio::time::sleep(grace).await;
        }
    };
    let header_timeout = app.config.limits.header_timeout();
    let rest_tls = app.tls.as_ref().map(|t| t.acceptor.clone());
    let rest = listen::serve_http(
        http,
        http::router(app.clone()),
        (app.connections.http.clone(), header_timeout),
        rest_tls,
        stopped.clone(),
    );
    let servers = async move {
        let Some(grpc) = grpc else { return rest.await };
        let incoming = listen::incoming(grpc, app.connections.grpc.clone());
        let routes = grpc::routes(app.clone(), stopped.clone()).await.map_err(std::io::Error::other)?;
        let mut builder = tonic::transport::Server::builder();
        if let Some(tls) = &app.tls {
            builder = builder.tls_config(tls.grpc.clone()).map_err(std::io::Error::other)?;
        }
        let grpc = builder
            .layer(tower_http::trace::TraceLayer::new_for_grpc().make_span_with(http::request_span()))
            .add_routes(routes)
            .serve_with_incoming_shutdown(incoming, wait(stopped));
        let (a, b) = tokio::join!(rest, grpc);
        a?;
        b.map_err(std::io::Error::other)
    };
    tokio::select! {
        done = servers => done,
        () = deadline => {
            tracing::warn!(grace_s = grace.as_secs(), "the grace period is over with connections still open; exiting");
            Ok(())
        }
    }
}
