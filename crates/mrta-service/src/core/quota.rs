//! Per-tenant quotas: live sessions, uploaded maps and their bytes, and events per second (a
//! token bucket). Over one, 429 with Retry-After (gRPC RESOURCE_EXHAUSTED with `retry-after`
//! metadata), naming the quota. The event bucket is per process: N replicas let a tenant
//! send N times its rate.

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::Instant;

use super::{ServiceError, Tenant};

/// A tenant's quotas; `[quotas]` sets every tenant's, `[quotas.tenant.NAME]` one tenant's.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QuotaConfig {
    /// Live sessions.
    pub sessions: u64,
    /// Uploaded maps, tenant copies of bundled maps included.
    pub maps: u64,
    /// The memory of all those maps together, in MiB (three bytes a cell).
    pub map_mb: u64,
    /// Events per second, sustained.
    pub events_per_s: f64,
    /// Events at once above that rate.
    pub events_burst: f64,
    /// Overrides for single tenants, by name; what one leaves out is the default's.
    pub tenant: HashMap<String, TenantQuota>,
}

/// One tenant's overrides.
#[derive(Debug, Clone, Default, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TenantQuota {
    pub sessions: Option<u64>,
    pub maps: Option<u64>,
    pub map_mb: Option<u64>,
    pub events_per_s: Option<f64>,
    pub events_burst: Option<f64>,
}

impl Default for QuotaConfig {
    fn default() -> Self {
        Self {
            sessions: 500,
            maps: 100,
            map_mb: 256,
            events_per_s: 2000.0,
            events_burst: 4000.0,
            tenant: HashMap::new(),
        }
    }
}

/// A tenant's quotas resolved.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quota {
    pub sessions: u64,
    pub maps: u64,
    pub map_bytes: u64,
    pub events_per_s: f64,
    pub events_burst: f64,
}

impl QuotaConfig {
    pub fn of(&self, tenant: &str) -> Quota {
        let o = self.tenant.get(tenant).cloned().unwrap_or_default();
        Quota {
            sessions: o.sessions.unwrap_or(self.sessions),
            maps: o.maps.unwrap_or(self.maps),
            map_bytes: o.map_mb.unwrap_or(self.map_mb) << 20,
            events_per_s: o.events_per_s.unwrap_or(self.events_per_s),
            events_burst: o.events_burst.unwrap_or(self.events_burst),
        }
    }

    /// Refuses rates that cannot work (a bucket that never fills).
    pub fn check(&self) -> Result<(), String> {
        let named = std::iter::once(("quotas".to_string(), self.of("")))
            .chain(self.tenant.keys().map(|t| (format!("quotas.tenant.{t}"), self.of(t))));
        for (name, q) in named {
            if !(q.events_per_s > 0.0 && q.events_per_s.is_finite()) {
                return Err(format!("{name}.events_per_s: {} must be a positive number", q.events_per_s));
            }
            if !(q.events_burst >= 1.0 && q.events_burst.is_finite()) {
                return Err(format!("{name}.events_burst: {} must be at least 1", q.events_burst));
            }
        }
        Ok(())
    }
}

/// The quotas and each tenant's event bucket.
pub struct Quotas {
    config: QuotaConfig,
    buckets: Mutex<HashMap<String, Bucket>>,
}

struct Bucket {
    tokens: f64,
    at: Instant,
}

/// The maps a tenant owns (uploads and copies of bundled maps): how many, and their bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MapUsage {
    pub maps: u64,
    pub bytes: u64,
}

impl Quotas {
    pub fn new(config: QuotaConfig) -> Self {
        Self { config, buckets: Mutex::default() }
    }

    pub fn of(&self, tenant: &Tenant) -> Quota {
        self.config.of(tenant.name())
    }

    /// Refuses one more session when `tenant` has `have` already.
    pub fn admit_session(&self, tenant: &Tenant, have: u64) -> Result<(), ServiceError> {
        count(tenant, "sessions", have, self.of(tenant).sessions)
    }

    /// Refuses a map of `adding` bytes when `tenant`'s maps (`owned`) are at its quota of
    /// maps already, or would pass its quota of their bytes.
    pub fn admit_map(&self, tenant: &Tenant, owned: MapUsage, adding: u64) -> Result<(), ServiceError> {
        let q = self.of(tenant);
        let MapUsage { maps, bytes: have } = owned;
        count(tenant, "maps", maps, q.maps)?;
        let limit = q.map_bytes;
        if have + adding <= limit {
            return Ok(());
        }
        Err(ServiceError::Quota {
            message: format!(
                "tenant {}: its maps take {have} bytes, with this one {}, past its quota (quotas.map_mb {})",
                tenant.name(),
                have + adding,
                limit >> 20
            ),
            retry_after_s: 60,
        })
    }

    /// Takes one event from `tenant`'s bucket, or says when the next one will be there.
    pub fn admit_event(&self, tenant: &Tenant) -> Result<(), ServiceError> {
        let q = self.of(tenant);
        let now = Instant::now();
        let mut buckets = self.buckets.lock().unwrap_or_else(|e| e.into_inner());
        let bucket =
            (buckets.entry(tenant.name().to_string())).or_insert(Bucket { tokens: q.events_burst, at: now });
        let refill = now.duration_since(bucket.at).as_secs_f64() * q.events_per_s;
        bucket.tokens = (bucket.tokens + refill).min(q.events_burst);
        bucket.at = now;
        if bucket.tokens >= 1.0 {
            bucket.tokens -= 1.0;
            return Ok(());
        }
        let wait = ((1.0 - bucket.tokens) / q.events_per_s).ceil().max(1.0) as u64;
        Err(ServiceError::Quota {
            message: format!(
                "tenant {}: more than {} events per second (quotas.events_per_s, burst {})",
                tenant.name(),
                q.events_per_s,
                q.events_burst
            ),
            retry_after_s: wait,
        })
    }
}

/// Refuses one more of `what` (a quota's name) when `tenant` has `have` of `limit`.
fn count(tenant: &Tenant, what: &str, have: u64, limit: u64) -> Result<(), ServiceError> {
    if have < limit {
        return Ok(());
    }
    Err(ServiceError::Quota {
        message: format!("tenant {}: {have} {what}, its quota (quotas.{what} {limit})", tenant.name()),
        retry_after_s: 60,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tenant_past_its_burst_waits_and_others_do_not() {
        let mut config = QuotaConfig { events_per_s: 1.0, events_burst: 3.0, ..QuotaConfig::default() };
        config.tenant.insert("big".into(), TenantQuota { events_burst: Some(10.0), ..Default::default() });
        let quotas = Quotas::new(config);
        let (small, big) = (Tenant::named("small"), Tenant::named("big"));
        for _ in 0..3 {
            quotas.admit_event(&small).unwrap();
        }
        let e = quotas.admit_event(&small).unwrap_err();
        assert!(
            matches!(&e, ServiceError::Quota { retry_after_s: 1, message } if message.contains("quotas.events_per_s")),
            "{e}"
        );
        for _ in 0..10 {
            quotas.admit_event(&big).unwrap();
        }
        assert_eq!(quotas.of(&big).sessions, 500, "the default where the override says nothing");
    }

    #[test]
    fn counts_and_bytes_past_the_quota_are_refused_naming_it() {
        let quotas = Quotas::new(QuotaConfig { sessions: 2, map_mb: 1, ..QuotaConfig::default() });
        let t = Tenant::named("t");
        assert!(quotas.admit_session(&t, 1).is_ok());
        let e = quotas.admit_session(&t, 2).unwrap_err();
        assert!(e.to_string().contains("quotas.sessions 2"), "{e}");
        assert!(quotas.admit_map(&t, MapUsage { maps: 0, bytes: 0 }, 1 << 20).is_ok());
        assert!(
            quotas
                .admit_map(&t, MapUsage { maps: 1, bytes: 1 }, 1 << 20)
                .unwrap_err()
                .to_string()
                .contains("quotas.map_mb 1")
        );
        assert!(
            quotas
                .admit_map(&t, MapUsage { maps: 100, bytes: 0 }, 1)
                .unwrap_err()
                .to_string()
                .contains("quotas.maps 100")
        );
        let bad = QuotaConfig { events_per_s: 0.0, ..QuotaConfig::default() };
        assert!(bad.check().unwrap_err().contains("quotas.events_per_s"));
    }
}
