//! The allocation service: a map registry, live sessions and one-shot solves behind REST (axum,
//! `rest.rs`) and gRPC (tonic, `grpc.rs`), thin mirrors over one core. The work is in [`App`],
//! which owns everything shared: maps, the distance-field cache, the policy catalog, the
//! sessions, and [`Exec`] (admission, the request timeout and the blocking pool). A session's
//! semantics are the library's [`crate::fleet::Fleet`]; this module adds only serving.

mod config;
mod error;
mod exec;
mod grpc;
mod maps;
pub mod metrics;
mod rest;
mod session;

use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::fleet::{Assignment, Event};
pub use config::{Limits, ServiceConfig};
pub use error::ServiceError;
pub use exec::{Exec, Work};
pub use maps::{MapEntry, MapInfo, MapRegistry};
pub use rest::{ROUTES, router};
pub use session::{Session, SessionView};

use crate::map::{DistanceCache, MapLimits};
use crate::policy::{Catalog, run_episode};
use crate::problem::{Instance, InstanceSpec};
use crate::sim::Schedule;

/// The bundled model the service decides with when a request names no policy.
pub const DEFAULT_POLICY: &str = "e2an-basic";

/// What creating a session answers.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SessionCreated {
    pub id: String,
    pub map_id: String,
    pub policy: String,
    pub assignments: Vec<Assignment>,
}

/// Everything the handlers share.
pub struct App {
    pub config: ServiceConfig,
    pub maps: MapRegistry,
    pub cache: DistanceCache,
    pub catalog: Catalog,
    /// Admission, the request timeout and the blocking pool, for both transports.
    pub exec: Exec,
    sessions: moka::sync::Cache<String, Arc<Mutex<Session>>>,
    /// Whether the service is ready (a map is registered), for gRPC health to follow.
    ready: tokio::sync::watch::Sender<bool>,
}

/// A request for an instance: the instance JSON with `map_id` in place of `map`, an optional
/// policy name and seed.
pub struct InstanceRequest {
    pub map: Arc<MapEntry>,
    pub policy: Option<String>,
    pub seed: u64,
    pub instance: Instance,
}

impl App {
    /// Registers the maps folder and opens the models folder.
    pub fn new(config: ServiceConfig) -> Result<Arc<Self>, String> {
        let maps = MapRegistry::default();
        let n = maps.load_dir(&config.maps_dir, config.map_limits())?;
        tracing::info!(maps = n, dir = %config.maps_dir.display(), "maps registered");
        let catalog = Catalog::new(&config.models_dir, config.device, DEFAULT_POLICY);
        tracing::info!(
            default_policy = catalog.default_policy(),
            provider = catalog.provider(),
            "policies ready"
        );
        let sessions = moka::sync::Cache::builder()
            .time_to_idle(Duration::from_secs(config.session_ttl_s.max(1)))
            .build();
        Ok(Arc::new(Self {
            cache: DistanceCache::new(config.cache_mb << 20),
            maps,
            catalog,
            sessions,
            exec: Exec::new(&config.limits),
            ready: tokio::sync::watch::Sender::new(n > 0),
            config,
        }))
    }

    /// Ready to serve: at least one map is registered (`/readyz` 200, gRPC health SERVING).
    pub fn ready(&self) -> bool {
        !self.maps.is_empty()
    }

    /// Readiness as it changes.
    pub fn watch_ready(&self) -> tokio::sync::watch::Receiver<bool> {
        self.ready.subscribe()
    }

    /// Registers an uploaded map (see [`MapRegistry::upload`]); the service may become ready.
    pub fn upload_map(&self, id: Option<&str>, text: &str) -> Result<(Arc<MapEntry>, bool), ServiceError> {
        let uploaded = self.maps.upload(id, text, self.config.map_limits())?;
        self.ready.send_replace(self.ready());
        Ok(uploaded)
    }

    /// Checks `spec` against the map `map_id` and the limits.
    pub fn prepare(
        &self,
        map_id: &str,
        policy: Option<String>,
        seed: u64,
        spec: InstanceSpec,
    ) -> Result<InstanceRequest, ServiceError> {
        let map = self.maps.find(map_id)?;
        let limits = &self.config.limits;
        for (what, n, limit) in
            [("robots", spec.robots.len(), limits.robots), ("tasks", spec.tasks.len(), limits.tasks)]
        {
            if n > limit {
                return Err(ServiceError::TooLarge {
                    message: format!("{what}: {n} {what}, at most {limit} (limits.{what})"),
                });
            }
        }
        let routing = map.routing(spec.connectivity);
        let instance = Instance::new(spec, routing, &self.cache)?;
        Ok(InstanceRequest { map, policy, seed, instance })
    }

    /// Runs the simulator to the end (blocking: call it off the async executor).
    pub fn solve(&self, req: InstanceRequest) -> Result<Schedule, ServiceError> {
        let (name, mut policy) = self.catalog.build(req.policy.as_deref(), req.seed)?;
        let span = tracing::info_span!("solve", map = %req.map.id, policy = %name);
        let _enter = span.enter();
        let schedule = run_episode(&req.instance, policy.as_mut())
            .map_err(|e| ServiceError::Internal(format!("episode failed: {e}")))?;
        schedule
            .validate(&req.instance)
            .map_err(|e| ServiceError::Internal(format!("schedule invalid: {e}")))?;
        Ok(schedule)
    }

    /// Creates a session and hands out the first assignments (blocking).
    pub fn create_session(&self, req: InstanceRequest) -> Result<SessionCreated, ServiceError> {
        let (name, policy) = self.catalog.build(req.policy.as_deref(), req.seed)?;
        let id = self.new_session_id()?;
        let span = tracing::info_span!("session", session = %id, policy = %name);
        let _enter = span.enter();
        let (session, assignments) = Session::start(
            id.clone(),
            req.map.clone(),
            name.clone(),
            req.instance,
            policy,
            &self.config.limits,
        )?;
        self.add_session(session)?;
        tracing::info!(assignments = assignments.len(), "session created");
        Ok(SessionCreated { id, map_id: req.map.id.clone(), policy: name, assignments })
    }

    /// Applies `event` to session `id` (blocking). An event carrying an `event_id` the session
    /// has seen gets the recorded reply and changes nothing, the shared map included.
    pub fn event(
        &self,
        id: &str,
        event_id: Option<String>,
        event: Event,
    ) -> Result<Vec<Assignment>, ServiceError> {
        let session = self.session(id)?;
        let mut s = self.lock(id, &session)?;
        let span = tracing::info_span!("event", session = %s.id, policy = %s.policy_name);
        let _enter = span.enter();
        if let Some(reply) = s.admit(event_id.as_deref(), &event)? {
            tracing::debug!("a retried event: the recorded reply");
            return Ok(reply);
        }
        let mut map = self.maps.find(&s.map.id)?;
        if let Event::CellsChanged { blocked, freed, time } = &event {
            // every check before the shared map changes, so a refused event changes nothing
            s.check_cells(*time, blocked)?;
            map = self.maps.update_cells(&map.id, blocked, freed)?;
        }
        s.apply(event_id, event, map, &self.cache)
    }

    /// Stores a new session, unless the sessions limit is reached.
    pub fn add_session(&self, session: Session) -> Result<(), ServiceError> {
        self.sessions.run_pending_tasks();
        if self.sessions.entry_count() >= self.config.limits.sessions {
            return Err(ServiceError::Exhausted {
                message: format!(
                    "{} live sessions, the limit (limits.sessions)",
                    self.config.limits.sessions
                ),
                retry_after_s: 5,
            });
        }
        self.sessions.insert(session.id.clone(), Arc::new(Mutex::new(session)));
        Ok(())
    }

    /// 128 bits from the operating system's generator, as `s-` and 26 base32 characters:
    /// unique, and nothing about one id tells another.
    pub fn new_session_id(&self) -> Result<String, ServiceError> {
        use rand::TryRngCore;
        let mut bytes = [0u8; 16];
        rand::rngs::OsRng
            .try_fill_bytes(&mut bytes)
            .map_err(|e| ServiceError::Internal(format!("the operating system's random generator: {e}")))?;
        Ok(format!("s-{}", base32(u128::from_be_bytes(bytes))))
    }

    /// The state of session `id` (blocking: it waits for the session's lock).
    pub fn view(&self, id: &str) -> Result<SessionView, ServiceError> {
        let session = self.session(id)?;
        Ok(self.lock(id, &session)?.view())
    }

    /// Session `id`'s lock. A decision that panicked (a bug) left its state half-changed: the
    /// session is dropped rather than served wrong.
    fn lock<'a>(
        &self,
        id: &str,
        session: &'a Mutex<Session>,
    ) -> Result<std::sync::MutexGuard<'a, Session>, ServiceError> {
        session.lock().map_err(|_| {
            self.sessions.invalidate(id);
            ServiceError::Internal(format!("session {id} was dropped after a failed decision"))
        })
    }

    pub fn session(&self, id: &str) -> Result<Arc<Mutex<Session>>, ServiceError> {
        self.sessions.get(id).ok_or_else(|| ServiceError::NotFound { what: "session", id: id.to_string() })
    }

    pub fn remove_session(&self, id: &str) -> Result<(), ServiceError> {
        self.sessions
            .remove(id)
            .map(|_| ())
            .ok_or_else(|| ServiceError::NotFound { what: "session", id: id.to_string() })
    }

    pub fn session_count(&self) -> u64 {
        self.sessions.run_pending_tasks();
        self.sessions.entry_count()
    }
}

impl ServiceConfig {
    pub fn map_limits(&self) -> MapLimits {
        MapLimits { max_width: self.limits.map_side, max_height: self.limits.map_side }
    }
}

/// Serves `app` over REST on `http` and, when given, over gRPC on `grpc`, until `shutdown`
/// resolves; then both stop accepting and drain what is in flight.
pub async fn serve(
    http: tokio::net::TcpListener,
    grpc: Option<tokio::net::TcpListener>,
    app: Arc<App>,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let (stop, stopped) = tokio::sync::watch::channel(false);
    tokio::spawn(async move {
        shutdown.await;
        let _ = stop.send(true);
    });
    let wait = |mut rx: tokio::sync::watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|&s| s).await;
    };
    let rest = axum::serve(http, router(app.clone())).with_graceful_shutdown(wait(stopped.clone()));
    let Some(grpc) = grpc else { return rest.await };
    let routes = grpc::routes(app).await.map_err(std::io::Error::other)?;
    let incoming = tokio_stream::wrappers::TcpListenerStream::new(grpc);
    let grpc = tonic::transport::Server::builder()
        .layer(tower_http::trace::TraceLayer::new_for_grpc().make_span_with(rest::request_span()))
        .add_routes(routes)
        .serve_with_incoming_shutdown(incoming, wait(stopped));
    let (a, b) = tokio::join!(rest, grpc);
    a?;
    b.map_err(std::io::Error::other)
}

/// `v` in 26 characters of lowercase RFC 4648 base32 (5 bits each, the first holding 3).
fn base32(v: u128) -> String {
    const ALPHABET: &[u8; 32] = b"abcdefghijklmnopqrstuvwxyz234567";
    (0..26).rev().map(|i| ALPHABET[((v >> (5 * i)) & 31) as usize] as char).collect()
}
