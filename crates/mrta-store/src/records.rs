//! What the store keeps, as Rust values: the rows of `migrations/`, decoded and checked.

use mrta_core::fleet::Assignment;
use mrta_core::problem::InstanceSpec;

/// One revision of a map.
#[derive(Debug, Clone, PartialEq)]
pub struct MapRecord {
    pub id: String,
    pub revision: u64,
    /// "bundled" or "uploaded".
    pub source: String,
    /// The grid in MovingAI text.
    pub grid: String,
}

/// How a session started.
#[derive(Debug, Clone)]
pub struct SessionRecord {
    pub id: String,
    /// Whose session it is.
    pub tenant: String,
    pub map_id: String,
    /// The map revision the session started on.
    pub map_revision: u64,
    pub policy: String,
    /// SHA-256 of the model file, for a model.
    pub model_sha256: Option<String>,
    pub seed: u64,
    /// The instance as created, `map` naming the map id.
    pub spec: InstanceSpec,
    /// What creating the session answered.
    pub first: Vec<Assignment>,
    pub created_ms: i64,
}

/// A revision as the store writes it: 16 hex digits.
pub fn revision_text(revision: u64) -> String {
    format!("{revision:016x}")
}

pub fn parse_revision(text: &str) -> Result<u64, String> {
    u64::from_str_radix(text, 16).map_err(|e| format!("map revision {text:?}: {e}"))
}

/// Milliseconds since the Unix epoch, now.
pub fn now_ms() -> i64 {
    let since = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
    since.as_millis() as i64
}
