//! Who a request comes from: API keys (bearer tokens) mapped to tenants by a keys file that
//! holds only each key's SHA-256, re-read when it changes or on SIGHUP. Without a keys file the
//! server is open, as one anonymous tenant, and only on loopback addresses.

use std::path::{Path, PathBuf};
use std::sync::{Arc, RwLock};
use std::time::{Duration, SystemTime};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::{App, ServiceError};

/// The tenant a request acts for: what it creates is its own, and it sees nothing of another's.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Tenant(Arc<str>);

impl Tenant {
    /// The one tenant of a server without a keys file.
    pub const ANONYMOUS: &'static str = "anonymous";

    pub fn anonymous() -> Self {
        Self(Self::ANONYMOUS.into())
    }

    /// A tenant by name, as the keys file and the store say it.
    pub fn named(name: &str) -> Self {
        Self(name.into())
    }

    pub fn name(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Display for Tenant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// The keys file as TOML: one `[[key]]` table per key.
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeysFile {
    #[serde(default)]
    pub key: Vec<KeyEntry>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeyEntry {
    pub tenant: String,
    /// SHA-256 of the key, 64 hex digits.
    pub sha256: String,
    /// When `mrta keys new` made it (RFC 3339), for the operator.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub created: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label: Option<String>,
}

/// Why a tenant name is not one: names go into logs and the store.
pub fn check_tenant_name(name: &str) -> Result<(), String> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-' || b == b'_');
    if !ok {
        return Err(format!("tenant {name:?}: use 1 to 64 of a-z, 0-9, '-' and '_'"));
    }
    if name == Tenant::ANONYMOUS {
        return Err(format!("tenant {name:?} is the name of the server's tenant without keys"));
    }
    Ok(())
}

/// The keys of a keys file, checked.
#[derive(Debug)]
pub struct Keys {
    entries: Vec<([u8; 32], Tenant)>,
}

impl Keys {
    pub fn parse(text: &str) -> Result<Self, String> {
        let file: KeysFile = toml::from_str(text).map_err(|e| e.to_string())?;
        let mut entries = Vec::with_capacity(file.key.len());
        for (i, k) in file.key.iter().enumerate() {
            let at = |m: String| format!("key {} (tenant {:?}): {m}", i + 1, k.tenant);
            check_tenant_name(&k.tenant).map_err(at)?;
            let digest = hex::decode(&k.sha256)
                .ok()
                .and_then(|d| <[u8; 32]>::try_from(d).ok())
                .ok_or_else(|| at("sha256: 64 hex digits, the SHA-256 of the key".into()))?;
            entries.push((digest, Tenant::named(&k.tenant)));
        }
        Ok(Self { entries })
    }

    pub fn load(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        Self::parse(&text).map_err(|e| format!("{}: {e}", path.display()))
    }

    /// The tenant of `key`, comparing its hash with every entry's in constant time (no early
    /// exit, no data-dependent branch), so the time taken says nothing about the keys.
    pub fn tenant(&self, key: &str) -> Option<Tenant> {
        let digest: [u8; 32] = Sha256::digest(key.as_bytes()).into();
        let mut found = None;
        for (stored, tenant) in &self.entries {
            let diff = stored.iter().zip(&digest).fold(0u8, |acc, (a, b)| acc | (a ^ b));
            if std::hint::black_box(diff) == 0 {
                found = Some(tenant.clone());
            }
        }
        found
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
}

/// `N` bytes from the operating system's generator: what secrets and ids are made of.
pub fn random_bytes<const N: usize>() -> Result<[u8; N], String> {
    use rand::TryRngCore;
    let mut bytes = [0u8; N];
    rand::rngs::OsRng
        .try_fill_bytes(&mut bytes)
        .map_err(|e| format!("the operating system's random generator: {e}"))?;
    Ok(bytes)
}

/// A new API key: `mrta_` and 256 random bits, in hex.
pub fn new_key() -> Result<String, String> {
    Ok(format!("mrta_{}", hex::encode(random_bytes::<32>()?)))
}

/// The SHA-256 of `key` in hex, as the keys file keeps it.
pub fn key_digest(key: &str) -> String {
    hex::encode(Sha256::digest(key.as_bytes()))
}

/// How the server tells tenants apart.
pub enum Auth {
    /// No keys file: one anonymous tenant (loopback only, or `--insecure-no-auth`).
    Open,
    Keys(KeyRing),
}

impl Auth {
    /// The keys of `config.keys_file`, or an open server where that is allowed.
    pub fn from_config(config: &super::ServiceConfig) -> Result<Self, String> {
        config.check_exposure()?;
        match &config.keys_file {
            Some(path) => {
                let ring = KeyRing::open(path)?;
                tracing::info!(file = %path.display(), keys = ring.current().len(), "API keys loaded");
                Ok(Auth::Keys(ring))
            }
            None => {
                tracing::warn!("no keys file (--keys): serving one anonymous tenant, without authentication");
                Ok(Auth::Open)
            }
        }
    }

    /// The tenant of a request's `Authorization` value (REST header or gRPC metadata).
    pub fn authenticate(&self, authorization: Option<&str>) -> Result<Tenant, ServiceError> {
        let ring = match self {
            Auth::Open => return Ok(Tenant::anonymous()),
            Auth::Keys(ring) => ring,
        };
        let unauthenticated = |message: &str| ServiceError::Unauthenticated { message: message.into() };
        let value = authorization
            .ok_or_else(|| unauthenticated("an API key is needed: Authorization: Bearer KEY"))?;
        let key = value
            .strip_prefix("Bearer ")
            .or_else(|| value.strip_prefix("bearer "))
            .ok_or_else(|| unauthenticated("Authorization: use the Bearer scheme, Bearer KEY"))?;
        ring.current().tenant(key.trim()).ok_or_else(|| unauthenticated("the API key is not known"))
    }

    pub fn is_open(&self) -> bool {
        matches!(self, Auth::Open)
    }
}

/// The keys file's current keys, reloaded when the file changes.
pub struct KeyRing {
    path: PathBuf,
    current: RwLock<(Arc<Keys>, Option<SystemTime>)>,
}

impl KeyRing {
    pub fn open(path: &Path) -> Result<Self, String> {
        let modified = modified(path);
        let keys = Keys::load(path)?;
        if keys.is_empty() {
            tracing::warn!(file = %path.display(), "the keys file holds no key: every request is refused");
        }
        Ok(Self { path: path.to_path_buf(), current: RwLock::new((Arc::new(keys), modified)) })
    }

    fn current(&self) -> Arc<Keys> {
        self.current.read().unwrap_or_else(|e| e.into_inner()).0.clone()
    }

    /// Reads the file again when it changed since the last read (`force`: in any case). A file
    /// that does not parse leaves the keys as they were, and says why.
    pub fn reload(&self, force: bool) {
        let modified = modified(&self.path);
        if !force && modified == self.current.read().unwrap_or_else(|e| e.into_inner()).1 {
            return;
        }
        match Keys::load(&self.path) {
            Ok(keys) => {
                tracing::info!(file = %self.path.display(), keys = keys.len(), "API keys reloaded");
                *self.current.write().unwrap_or_else(|e| e.into_inner()) = (Arc::new(keys), modified);
            }
            Err(e) => tracing::error!(error = %e, "the keys file did not load; the previous keys stay"),
        }
    }

    /// Reloads `app`'s keys on a change of the file (checked every second) and on SIGHUP,
    /// while the app lives.
    pub fn watch(app: std::sync::Weak<App>) {
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_secs(1));
            #[cfg(unix)]
            let mut hup = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::hangup()).ok();
            loop {
                #[cfg(unix)]
                let forced = tokio::select! {
                    _ = tick.tick() => false,
                    Some(()) = async { match hup.as_mut() { Some(h) => h.recv().await, None => None } } => true,
                };
                #[cfg(not(unix))]
                let forced = {
                    tick.tick().await;
                    false
                };
                let Some(app) = app.upgrade() else { return };
                if let Auth::Keys(keys) = &app.auth {
                    keys.reload(forced);
                }
            }
        });
    }
}

fn modified(path: &Path) -> Option<SystemTime> {
    std::fs::metadata(path).and_then(|m| m.modified()).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_key_finds_its_tenant_and_nothing_else_does() {
        let (a, b) = (new_key().unwrap(), new_key().unwrap());
        assert_ne!(a, b);
        let text = format!(
            "[[key]]\ntenant = \"acme\"\nsha256 = \"{}\"\n\n[[key]]\ntenant = \"globex\"\nsha256 = \"{}\"\n",
            key_digest(&a),
            key_digest(&b)
        );
        let keys = Keys::parse(&text).unwrap();
        assert_eq!(keys.tenant(&a), Some(Tenant::named("acme")));
        assert_eq!(keys.tenant(&b), Some(Tenant::named("globex")));
        assert_eq!(keys.tenant("mrta_00"), None);
        assert_eq!(keys.tenant(&key_digest(&a)), None, "the hash is not a key");
        assert!(!text.contains(&a), "the file keeps no key");
    }

    #[test]
    fn a_bad_keys_file_names_the_entry_and_the_field() {
        let e = Keys::parse("[[key]]\ntenant = \"acme\"\nsha256 = \"abc\"\n").unwrap_err();
        assert!(e.contains("key 1") && e.contains("sha256"), "{e}");
        let e = Keys::parse(&format!("[[key]]\ntenant = \"Acme!\"\nsha256 = \"{}\"\n", "0".repeat(64)))
            .unwrap_err();
        assert!(e.contains("Acme!"), "{e}");
        let e = Keys::parse("[[key]]\ntenant = \"acme\"\nsha = \"x\"\n").unwrap_err();
        assert!(e.contains("sha"), "{e}");
    }

    #[test]
    fn only_a_bearer_key_authenticates() {
        let key = new_key().unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys.toml");
        std::fs::write(&path, format!("[[key]]\ntenant = \"acme\"\nsha256 = \"{}\"\n", key_digest(&key)))
            .unwrap();
        let auth = Auth::Keys(KeyRing::open(&path).unwrap());
        assert_eq!(auth.authenticate(Some(&format!("Bearer {key}"))).unwrap(), Tenant::named("acme"));
        for bad in [None, Some(key.as_str()), Some("Bearer mrta_0"), Some("Basic YWNtZTp4")] {
            assert!(matches!(auth.authenticate(bad), Err(ServiceError::Unauthenticated { .. })), "{bad:?}");
        }
        assert_eq!(Auth::Open.authenticate(None).unwrap(), Tenant::anonymous());
    }
}
