//! The service's core, which both transports call: maps, sessions, solves, admission and the
//! cores. [`App`] owns everything shared: maps, the distance-field cache, the policy catalog,
//! the sessions, and [`Exec`] (admission, the request timeout and the blocking pool). A
//! session's semantics are the library's [`mrta_core::session::Session`]; this adds serving.

mod admission;
pub mod auth;
pub(crate) mod budget;
pub mod calls;
mod durable;
mod events;
mod exec;
mod follow;
mod held;
mod improve;
pub(crate) mod maps;
pub(crate) mod quota;
mod reads;
mod served;
mod served_maps;
mod solver;
mod watch;

use std::sync::Arc;
use std::time::Duration;

pub use auth::{Auth, KeyRing, Tenant};
pub use budget::{MemoryBudget, MemoryBytes, MemoryConfig, footprint};
use durable::Durable;
pub use events::Answered;
pub use exec::{Exec, Work};
pub use follow::{HISTORY_MAX, Note, Since};
pub use improve::{ImproveConfig, Improver};
pub use maps::{MapEntry, MapRegistry};
use mrta_core::fleet::Assignment;
pub use quota::{MapUsage, QuotaConfig, Quotas, TenantQuota};
use served::Identity;
pub use served::Served;
pub use served_maps::Maps;
pub use solver::Solver;
pub use watch::{Change, Message, PlanChange, Viewer, Watchers};

use crate::{Limits, ServiceConfig, ServiceError, metrics, tls};

use held::{Held, HeldSessions};
use mrta_core::map::{DistanceCache, MapLimits};
use mrta_core::policy::Catalog;
use mrta_core::problem::{Instance, InstanceSpec};
use mrta_store::{SessionRecord, Store, now_ms, redact};

/// The bundled model the service decides with when a request names no policy.
pub const DEFAULT_POLICY: &str = "e2an-basic";

/// What creating a session answers (its wire shapes: [`api::v1`]).
#[derive(Debug, Clone)]
pub struct SessionCreated {
    pub id: String,
    pub map_id: String,
    pub policy: String,
    pub assignments: Vec<Assignment>,
}

/// Everything the handlers share.
pub struct App {
    pub config: ServiceConfig,
    /// The maps, kept in line with the store.
    pub maps: Maps,
    /// The policy catalog and the distance-field cache.
    pub solver: Solver,
    /// Admission, the request timeout and the blocking pool, for both transports.
    pub exec: Exec,
    /// Who each request comes from.
    pub auth: Auth,
    /// The certificate both transports serve, when TLS is on.
    pub tls: Option<tls::Tls>,
    /// The sessions this process holds: all of them without a store; with one, a cache of
    /// the stored sessions (a miss restores the session from its log).
    pub sessions: HeldSessions,
    /// What work in flight may take (memory.in_flight_mb, memory.request_mb).
    pub budget: MemoryBudget,
    pub quotas: Quotas,
    /// Where sessions and maps are kept (none: `--store memory`).
    durable: Arc<Durable>,
    /// Who watches which session, for the changes this process accepts.
    pub watchers: Watchers,
    /// The open-connection caps of both transports.
    pub connections: crate::listen::Connections,
    /// Plans improved between events, on spare cores (`[improve]`).
    pub improver: Improver,
}

/// A request for an instance, checked and weighed (its memory reserved) but not yet built:
/// the instance JSON with `map_id` in place of `map`, an optional policy name and seed.
pub struct Weighed {
    pub tenant: Tenant,
    pub map: Arc<MapEntry>,
    /// The policy that runs: the one asked for, or the default for the instance.
    pub policy: String,
    pub seed: u64,
    /// The instance as asked for, which a store keeps.
    pub spec: InstanceSpec,
    /// What it takes, reserved from the budget until the request ends.
    pub footprint: budget::Footprint,
    pub memory: budget::Hold,
    /// A solve's search budget (`budget_ms`, counting from the request's arrival): `None`
    /// runs the policy once.
    pub search: Option<mrta_core::policy::Budget>,
}

/// A weighed request with its instance built (its distances computed).
pub struct InstanceRequest {
    pub weighed: Weighed,
    pub instance: Instance,
}

impl App {
    /// Registers the maps folder, opens the models folder and the store (bringing the schema
    /// up to date and registering the maps kept there), and starts expiring idle sessions.
    pub async fn open(config: ServiceConfig) -> Result<Arc<Self>, String> {
        let registry = MapRegistry::default();
        let n = registry.load_dir(&config.maps_dir, config.map_limits())?;
        tracing::info!(maps = n, dir = %config.maps_dir.display(), "maps registered");
        let store = match config.store.as_str() {
            "memory" => None,
            url => Some(Store::open(url).await.map_err(|e| e.to_string())?),
        };
        let catalog = Catalog::new(&config.models_dir, config.device, config.batch, DEFAULT_POLICY);
        tracing::info!(
            default_policy = catalog.default_policy(),
            provider = catalog.provider(),
            "policies ready"
        );
        let ttl = Duration::from_secs(config.session_ttl_s.max(1));
        let memory = config.check_fit()?;
        let bundled = registry.bytes();
        if bundled > memory.maps {
            let (dir, mib) = (config.maps_dir.display(), |b: u64| b.div_ceil(1 << 20));
            return Err(format!(
                "the maps of {dir} keep {} MiB, more than memory.maps_mb {}",
                mib(bundled),
                mib(memory.maps)
            ));
        }
        config.quotas.check()?;
        config.improve.check()?;
        if let Some(name) = &config.session_policy {
            catalog.build(Some(name), 0).map_err(|e| format!("session_policy: {e}"))?;
        }
        let durable = Arc::new(Durable::new(store));
        let maps = Maps::new(registry, durable.clone(), config.map_limits());
        if let Some(store) = &durable.store {
            let uploaded = maps.sync(store).await.map_err(|e| e.to_string())?;
            let sessions = store.session_count(None).await.map_err(|e| e.to_string())?;
            tracing::info!(store = %redact(&config.store), uploaded_maps = uploaded, sessions, "store open");
        }
        let app = Self {
            sessions: HeldSessions::new(ttl, memory.sessions),
            budget: MemoryBudget::new(memory),
            quotas: Quotas::new(config.quotas.clone()),
            solver: Solver { catalog, cache: DistanceCache::new(config.cache_mb << 20) },
            maps,
            exec: Exec::new(&config.limits),
            auth: Auth::from_config(&config)?,
            tls: config.tls()?,
            durable,
            watchers: Watchers::new(config.limits.viewers, config.limits.watch_buffer),
            connections: crate::listen::Connections::new(&config.limits),
            improver: Improver::new(config.improve.clone()),
            config,
        };
        let app = Arc::new(app);
        if app.durable.store.is_some() {
            tokio::spawn(durable::expire_sessions(Arc::downgrade(&app), ttl));
        }
        if !app.auth.is_open() {
            KeyRing::watch(Arc::downgrade(&app));
        }
        Improver::start(&app);
        Ok(app)
    }

    /// Registers an uploaded map within `tenant`'s quotas and the memory budget.
    pub fn upload_map(
        &self,
        tenant: &Tenant,
        id: Option<&str>,
        text: &str,
    ) -> Result<(Arc<MapEntry>, bool), ServiceError> {
        self.maps.upload(tenant, id, text, |grid| self.admit_map(tenant, grid))
    }

    /// The policy of a new session whose request names none (`session_policy`, checked at
    /// start; by default the plan).
    pub fn session_policy(&self) -> String {
        self.config.session_policy.clone().unwrap_or_else(|| self.solver.catalog.session_default())
    }

    /// Checks `spec` against the map `map_id` and the limits, and reserves its memory: cheap,
    /// so a request the budget cannot take is refused before it waits for a core. Without a
    /// `policy` it gets `default` (or what fits its payload types: [`Catalog::choose_or`]).
    pub fn weigh(
        &self,
        tenant: &Tenant,
        map_id: &str,
        policy: Option<String>,
        default: &str,
        seed: u64,
        spec: InstanceSpec,
    ) -> Result<Weighed, ServiceError> {
        let map = self.maps.find(tenant, map_id)?;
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
        // a policy that cannot serve the instance is refused at once, and so is an instance
        // that needs more memory than it may take
        let policy = self.solver.catalog.choose_or(policy.as_deref(), default, spec.payload_types)?;
        let (footprint, memory) = self.reserve(&spec, &map, &policy)?;
        Ok(Weighed { tenant: tenant.clone(), map, policy, seed, spec, footprint, memory, search: None })
    }

    /// Creates a session and hands out the first assignments (blocking).
    pub fn create_session(&self, req: InstanceRequest) -> Result<SessionCreated, ServiceError> {
        let InstanceRequest { weighed: w, instance } = req;
        let (name, policy) = self.solver.catalog.build(Some(&w.policy), w.seed)?;
        let id = served::new_id()?;
        let span = tracing::info_span!("session", session = %id, policy = %name);
        let _enter = span.enter();
        let who = Identity {
            id: id.clone(),
            tenant: w.tenant.clone(),
            map: w.map.clone(),
            policy_name: name.clone(),
        };
        let (session, assignments) = Served::start(who, instance, policy, &self.config.limits)?;
        let record = SessionRecord {
            id: id.clone(),
            tenant: w.tenant.name().to_string(),
            map_id: w.map.id.clone(),
            map_revision: w.map.revision(),
            policy: name.clone(),
            model_sha256: self.solver.catalog.model_sha256(&name),
            seed: w.seed,
            spec: InstanceSpec { map: w.map.id.clone(), ..w.spec },
            first: assignments.clone(),
            created_ms: now_ms(),
        };
        // the session exists for its client only once the client holds its id: nothing is kept
        // for a request that gave up, and one that gives up while it is kept takes it back
        let gave_up = || ServiceError::request_timeout();
        if mrta_core::cancel::requested() {
            return Err(gave_up());
        }
        self.add_session(session, record, w.footprint.resident)?;
        if mrta_core::cancel::requested() {
            self.durable.unstore_session(&id)?;
            self.sessions.remove(&id);
            tracing::info!("session created and taken back: its request gave up");
            return Err(gave_up());
        }
        if mrta_core::policy::PlanSpec::parse(&name).is_some() {
            self.improver.owe(w.tenant.name(), &id);
        }
        tracing::info!(assignments = assignments.len(), "session created");
        let map_id = w.map.public_id().to_string();
        Ok(SessionCreated { id, map_id, policy: name, assignments })
    }

    /// Deletes `tenant`'s map `id` or resets its copy of a bundled one, unless sessions of its
    /// run on it (`Conflict`, naming them: a session's map is not taken from under it).
    pub fn delete_map(&self, tenant: &Tenant, id: &str) -> Result<(), ServiceError> {
        let on: Vec<String> =
            self.sessions_of(tenant)?.into_iter().filter(|s| s.map_id == id).map(|s| s.id).collect();
        if !on.is_empty() {
            let named = on.iter().take(5).cloned().collect::<Vec<_>>().join(", ");
            let more = if on.len() > 5 { format!(" and {} more", on.len() - 5) } else { String::new() };
            return Err(ServiceError::Conflict {
                field: Some("id".into()),
                message: format!(
                    "{} session(s) run on map {id}: {named}{more}; end them first (DELETE /v1/sessions/ID)",
                    on.len()
                ),
            });
        }
        self.maps.delete(tenant, id)
    }

    /// Session `id`, restored from the store when this process does not hold it (once, however
    /// many requests ask at the same moment).
    pub fn session(&self, id: &str) -> Result<Arc<Held>, ServiceError> {
        if let Some(held) = self.sessions.get(id) {
            return Ok(held);
        }
        if self.durable.store.is_none() {
            return Err(ServiceError::NotFound { what: "session", id: id.to_string() });
        }
        // requests for the same session wait for this restore holding their cores: it keeps
        // its own to its end
        let restore = || {
            let restored = mrta_core::cores::unshared(|| self.restore(id));
            restored.map(|(s, bytes)| Held::new(s, bytes))
        };
        self.sessions.get_or_load(id, restore).map_err(ServiceError::shared)
    }

    /// Forgets session `id`, in the store too (blocking).
    pub fn remove_session(&self, tenant: &Tenant, id: &str) -> Result<(), ServiceError> {
        let session = self.session(id)?;
        self.sessions.lock(id, &session.session)?.owned_by(tenant)?;
        // the store first: a request meanwhile finds the held copy, and once that is gone,
        // nothing to restore it from
        let stored = self.durable.unstore_session(id)?;
        self.watchers.close(id);
        if self.sessions.remove(id) || stored {
            Ok(())
        } else {
            Err(ServiceError::NotFound { what: "session", id: id.to_string() })
        }
    }
}

impl ServiceConfig {
    pub fn map_limits(&self) -> MapLimits {
        MapLimits { max_width: self.limits.map_side, max_height: self.limits.map_side }
    }
}
