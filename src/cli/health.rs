//! `mrta health`: whether a server is ready, as an exit code, for a container's HEALTHCHECK and
//! a compose or cluster probe (which have no curl).

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::Duration;

use clap::Args;

use super::{Result, bad, internal};

/// Exit 0 when the server's `/readyz` answers 200 (a map is registered), 1 when it does not
/// answer or is not ready, 2 for a bad address. Plain HTTP only: with TLS on, probe
/// `/readyz` with `curl --cacert`, or the gRPC health service.
#[derive(Args)]
pub struct HealthArgs {
    /// The server's REST address, HOST:PORT [default: MRTA_HTTP, as `mrta serve` reads it, an
    /// unspecified host (0.0.0.0) meaning this machine; else 127.0.0.1:8080].
    #[arg(long)]
    pub http: Option<String>,
    /// How long to wait for the answer, in milliseconds.
    #[arg(long, default_value_t = 2000)]
    pub timeout_ms: u64,
    /// Ask again every 100 ms until the server is ready or this many seconds have passed (for
    /// a script that has just started one) [default: 0, ask once].
    #[arg(long, default_value_t = 0)]
    pub wait_s: u64,
}

pub fn run(a: &HealthArgs) -> Result {
    let given = a.http.clone().or_else(|| std::env::var("MRTA_HTTP").ok()).unwrap_or("127.0.0.1:8080".into());
    let mut addr: SocketAddr = (given.to_socket_addrs())
        .map_err(|e| bad(format!("--http {given}: {e}")))?
        .next()
        .ok_or_else(|| bad(format!("--http {given}: no address")))?;
    if addr.ip().is_unspecified() {
        addr.set_ip(std::net::Ipv4Addr::LOCALHOST.into());
    }
    let timeout = Duration::from_millis(a.timeout_ms.max(1));
    let until = std::time::Instant::now() + Duration::from_secs(a.wait_s);
    loop {
        match ask(addr, timeout) {
            Err(_) if std::time::Instant::now() < until => {
                std::thread::sleep(Duration::from_millis(100));
            }
            done => return done,
        }
    }
}

/// One `GET /readyz`: Ok when it answers 200.
fn ask(addr: SocketAddr, timeout: Duration) -> Result {
    let not_ready = |why: String| internal(format!("{addr} is not ready: {why}"));
    let mut c = TcpStream::connect_timeout(&addr, timeout).map_err(|e| not_ready(e.to_string()))?;
    c.set_read_timeout(Some(timeout)).and_then(|()| c.set_write_timeout(Some(timeout))).map_err(internal)?;
    let request = format!("GET /readyz HTTP/1.1\r\nhost: {addr}\r\nconnection: close\r\n\r\n");
    c.write_all(request.as_bytes()).map_err(|e| not_ready(e.to_string()))?;
    let mut answer = Vec::new();
    c.read_to_end(&mut answer).map_err(|e| not_ready(e.to_string()))?;
    let answer = String::from_utf8_lossy(&answer);
    let status = answer.lines().next().unwrap_or_default();
    if status.starts_with("HTTP/1.1 200") {
        println!("ready: {addr}");
        return Ok(());
    }
    let body = answer.split("\r\n\r\n").nth(1).unwrap_or_default().trim();
    Err(not_ready(format!("{status} {body}")))
}
