//! `mrta bench flood`: how fast a running server answers a normal client while one peer holds
//! thousands of idle connections open to it: for each port (REST, gRPC) and each kind of idle
//! connection (a socket that says nothing, an HTTP/2 preface and nothing after it, an HTTP/1
//! keep-alive connection after one request), the flood is opened from `--from` and then
//! requests from the machine's own address each open a fresh connection and time their answer
//! (REST: `GET /v1/policies`; gRPC: a health check). A row without a flood is the baseline.

use std::net::{IpAddr, SocketAddr};
use std::time::{Duration, Instant};

use serde::Serialize;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpSocket, TcpStream};

/// What to flood and how.
pub struct FloodSpec {
    pub rest: SocketAddr,
    pub grpc: Option<SocketAddr>,
    /// The flooding peer's address (a loopback alias such as 127.0.0.2 for a local server).
    pub from: IpAddr,
    /// Idle connections the peer opens for each row.
    pub connections: usize,
    /// Timed requests per row.
    pub requests: usize,
    /// A bearer key for REST, when the server wants one.
    pub key: Option<String>,
}

/// One row: a port, a kind of flood, and the timed requests beside it.
#[derive(Debug, Clone, Serialize)]
pub struct FloodRow {
    pub port: &'static str,
    pub flood: &'static str,
    /// Idle connections the peer opened (the server may have closed many of them at once).
    pub opened: usize,
    pub requests: usize,
    /// Requests with no good answer within 5 s.
    pub failed: usize,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
}

#[derive(Clone, Copy)]
enum Idle {
    None,
    Tcp,
    Http2Preface,
    Http1KeepAlive,
}

impl Idle {
    const ALL: [Idle; 4] = [Idle::None, Idle::Tcp, Idle::Http2Preface, Idle::Http1KeepAlive];

    fn name(self) -> &'static str {
        match self {
            Idle::None => "none",
            Idle::Tcp => "tcp, silent",
            Idle::Http2Preface => "http/2 preface only",
            Idle::Http1KeepAlive => "http/1 keep-alive",
        }
    }
}

const ANSWER_WITHIN: Duration = Duration::from_secs(5);

/// Every row, one after the other; `progress` hears each row's name as it starts.
pub fn bench_flood(spec: &FloodSpec, progress: &dyn Fn(&str)) -> Result<Vec<FloodRow>, String> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| e.to_string())?;
    let ports = std::iter::once(("rest", spec.rest)).chain(spec.grpc.map(|g| ("grpc", g)));
    let mut rows = Vec::new();
    for (port, addr) in ports {
        for idle in Idle::ALL {
            progress(&format!("{port}, flood: {}", idle.name()));
            rows.push(runtime.block_on(row(spec, port, addr, idle))?);
        }
    }
    Ok(rows)
}

async fn row(spec: &FloodSpec, port: &'static str, addr: SocketAddr, idle: Idle) -> Result<FloodRow, String> {
    let flood = match idle {
        Idle::None => Vec::new(),
        _ => open(addr, spec.from, idle, spec.connections).await?,
    };
    let (mut ms, mut failed) = (Vec::with_capacity(spec.requests), 0);
    for _ in 0..spec.requests {
        let started = Instant::now();
        let answered = match port {
            "rest" => rest_request(addr, spec.key.as_deref()).await,
            _ => grpc_request(addr).await,
        };
        match answered {
            Ok(()) => ms.push(started.elapsed().as_secs_f64() * 1e3),
            Err(_) => failed += 1,
        }
    }
    let opened = flood.len();
    drop(flood);
    // the server sees the flood go before the next row's
    tokio::time::sleep(Duration::from_millis(500)).await;
    let at = |p: f64| super::percentile(&ms, p).unwrap_or(f64::NAN);
    Ok(FloodRow {
        port,
        flood: idle.name(),
        opened,
        requests: spec.requests,
        failed,
        p50_ms: at(0.5),
        p99_ms: at(0.99),
        max_ms: at(1.0),
    })
}

/// `n` idle connections of kind `idle` from `from` to `to`.
async fn open(to: SocketAddr, from: IpAddr, idle: Idle, n: usize) -> Result<Vec<TcpStream>, String> {
    let mut held = Vec::with_capacity(n);
    for _ in 0..n {
        let socket = match from {
            IpAddr::V4(_) => TcpSocket::new_v4(),
            IpAddr::V6(_) => TcpSocket::new_v6(),
        }
        .map_err(|e| e.to_string())?;
        socket.bind(SocketAddr::new(from, 0)).map_err(|e| format!("--from {from}: {e}"))?;
        // a server whose backlog is full leaves a connect hanging: that one is not held
        let Ok(Ok(mut c)) = tokio::time::timeout(Duration::from_secs(1), socket.connect(to)).await else {
            continue;
        };
        let said: &[u8] = match idle {
            Idle::None | Idle::Tcp => b"",
            Idle::Http2Preface => b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n",
            Idle::Http1KeepAlive => b"GET /healthz HTTP/1.1\r\nhost: flood\r\n\r\n",
        };
        if c.write_all(said).await.is_ok() && matches!(idle, Idle::Http1KeepAlive) {
            // its answer read, the connection sits idle between requests
            let _ = tokio::time::timeout(Duration::from_millis(200), c.read(&mut [0u8; 1024])).await;
        }
        held.push(c);
    }
    Ok(held)
}

/// `GET /v1/policies` on a fresh connection, answered 200.
async fn rest_request(addr: SocketAddr, key: Option<&str>) -> Result<(), String> {
    let exchange = async {
        let mut c = TcpStream::connect(addr).await.map_err(|e| e.to_string())?;
        let auth = key.map(|k| format!("authorization: Bearer {k}\r\n")).unwrap_or_default();
        let request = format!("GET /v1/policies HTTP/1.1\r\nhost: {addr}\r\n{auth}connection: close\r\n\r\n");
        c.write_all(request.as_bytes()).await.map_err(|e| e.to_string())?;
        let mut answer = Vec::new();
        c.read_to_end(&mut answer).await.map_err(|e| e.to_string())?;
        match answer.starts_with(b"HTTP/1.1 200") {
            true => Ok(()),
            false => Err(String::from_utf8_lossy(&answer[..answer.len().min(80)]).into_owned()),
        }
    };
    tokio::time::timeout(ANSWER_WITHIN, exchange).await.map_err(|_| "no answer in time".to_string())?
}

/// A gRPC health check on a fresh channel, answered.
async fn grpc_request(addr: SocketAddr) -> Result<(), String> {
    let endpoint = tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
        .map_err(|e| e.to_string())?
        .connect_timeout(ANSWER_WITHIN)
        .timeout(ANSWER_WITHIN);
    let channel = endpoint.connect().await.map_err(|e| e.to_string())?;
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
    health.check(tonic_health::pb::HealthCheckRequest::default()).await.map_err(|e| e.to_string())?;
    Ok(())
}
