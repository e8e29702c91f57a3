//! The map registry: maps by key, each with its revision (the grid's content fingerprint) and
//! a routing view per connectivity. Distance fields live in the shared `DistanceCache`, keyed by
//! key and revision, so every session and protocol reuses them.
//!
//! Keys: a bundled map (the maps folder) is its file stem, read-only and seen by every tenant.
//! A tenant's map (an upload, or its changed copy of a bundled map) is `TENANT/ID`, seen only
//! by that tenant, under `ID`; map ids have no `/`, so keys never clash. Maps uploaded before
//! tenants existed keep their bare ids and belong to the anonymous tenant.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, RwLock};

use super::{MapUsage, ServiceError, Tenant};
use crate::api::v1::views::{CopyOf, MapInfo};
use mrta_core::map::{Cell, Connectivity, Grid, MapLimits, RoutingMap, parse_map, to_movingai};
use mrta_store::MapRecord;

/// What a map keeps in memory per cell: its free flag and a move mask per connectivity.
const BYTES_PER_CELL: u64 = 3;

/// The memory a map of `cells` keeps, as quotas and the maps' budget count it.
pub fn map_bytes(cells: usize) -> u64 {
    cells as u64 * BYTES_PER_CELL
}

/// The id a tenant knows map `key` by: the key without the tenant.
pub fn public_id(key: &str) -> &str {
    key.split_once('/').map_or(key, |(_, id)| id)
}

/// A map change's keys: the map it starts from, and the key the changed map goes under.
pub struct MapKeys<'a> {
    pub from: &'a str,
    pub into: &'a str,
}

/// The key of tenant `tenant`'s map `id`.
pub fn tenant_key(tenant: &Tenant, id: &str) -> String {
    format!("{tenant}/{id}")
}

/// One registered map.
#[derive(Debug)]
pub struct MapEntry {
    /// The registry's (and the store's) key: see the module's comment.
    pub id: String,
    pub source: &'static str,
    pub grid: Arc<Grid>,
    four: Arc<RoutingMap>,
    eight: Arc<RoutingMap>,
}

impl MapEntry {
    fn new(id: String, source: &'static str, grid: Grid) -> Self {
        let grid = Arc::new(grid);
        let four = Arc::new(RoutingMap::new(id.as_str(), grid.clone(), Connectivity::Four));
        let eight = Arc::new(RoutingMap::new(id.as_str(), grid.clone(), Connectivity::Eight));
        Self { id, source, grid, four, eight }
    }

    pub fn routing(&self, connectivity: Connectivity) -> &Arc<RoutingMap> {
        match connectivity {
            Connectivity::Four => &self.four,
            Connectivity::Eight => &self.eight,
        }
    }

    pub fn revision(&self) -> u64 {
        self.eight.revision()
    }

    /// The id its tenant knows it by: the key without the tenant.
    pub fn public_id(&self) -> &str {
        public_id(&self.id)
    }

    /// A bundled map every tenant shares (read-only).
    pub fn is_shared(&self) -> bool {
        self.source == "bundled" && !self.id.contains('/')
    }

    /// Whether `tenant` may change this map in place: its own upload or copy.
    pub fn owned_by(&self, tenant: &Tenant) -> bool {
        match self.id.split_once('/') {
            Some((owner, _)) => owner == tenant.name(),
            None => !self.is_shared() && tenant.name() == Tenant::ANONYMOUS,
        }
    }

    pub fn visible_to(&self, tenant: &Tenant) -> bool {
        self.is_shared() || self.owned_by(tenant)
    }

    /// This revision as the store keeps it.
    pub fn record(&self) -> MapRecord {
        let (id, source, grid) = (self.id.clone(), self.source.to_string(), to_movingai(&self.grid));
        MapRecord { id, revision: self.revision(), source, grid }
    }

    /// A revision the store kept, parsed again.
    pub fn from_record(record: &MapRecord, limits: MapLimits) -> Result<Self, String> {
        let file = Path::new(&record.id);
        let grid =
            parse_map(&record.grid, file, limits).map_err(|e| format!("stored map {}: {e}", record.id))?;
        let source = if record.source == "bundled" { "bundled" } else { "uploaded" };
        let entry = Self::new(record.id.clone(), source, grid);
        if entry.revision() != record.revision {
            return Err(format!(
                "stored map {} revision {:016x} has other content",
                record.id, record.revision
            ));
        }
        Ok(entry)
    }

    /// A tenant's changed copy of a bundled map (its events changed cells of it).
    pub fn is_copy(&self) -> bool {
        self.source == "bundled" && self.id.contains('/')
    }

    /// What `GET /v1/maps/{id}` says of this map; `bundled`, for a copy, is the map it was
    /// copied from, so the cells changed since are listed.
    pub fn info(&self, bundled: Option<&MapEntry>) -> MapInfo {
        let copy = match bundled.filter(|_| self.is_copy()) {
            Some(b) if b.grid.width() == self.grid.width() && b.grid.height() == self.grid.height() => {
                let (mut blocked, mut freed) = (Vec::new(), Vec::new());
                for i in 0..self.grid.len() {
                    match (b.grid.is_free_index(i), self.grid.is_free_index(i)) {
                        (true, false) => blocked.push(self.grid.cell(i)),
                        (false, true) => freed.push(self.grid.cell(i)),
                        _ => {}
                    }
                }
                Some(CopyOf { id: b.id.clone(), revision: format!("{:016x}", b.revision()), blocked, freed })
            }
            _ => None,
        };
        MapInfo {
            id: self.public_id().to_string(),
            revision: format!("{:016x}", self.revision()),
            width: self.grid.width(),
            height: self.grid.height(),
            free_cells: self.grid.free_count(),
            source: if self.is_copy() { "copy" } else { self.source },
            copy_of: copy,
        }
    }
}

/// Maps by id.
#[derive(Debug, Default)]
pub struct MapRegistry {
    maps: RwLock<BTreeMap<String, Arc<MapEntry>>>,
}

/// A map id: letters, digits, `-`, `_`, `.`, `@`; 1 to 100 characters.
pub fn check_id(id: &str) -> Result<(), ServiceError> {
    let ok = (1..=100).contains(&id.len())
        && id.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.' | '@'));
    if ok {
        Ok(())
    } else {
        Err(ServiceError::invalid(
            "id",
            format!("{id:?}: use 1 to 100 letters, digits, '-', '_', '.' or '@'"),
        ))
    }
}

impl MapRegistry {
    /// Registers every `*.map` in `dir` under its file stem.
    pub fn load_dir(&self, dir: &Path, limits: MapLimits) -> Result<usize, String> {
        let entries =
            std::fs::read_dir(dir).map_err(|e| format!("{}: cannot read maps folder: {e}", dir.display()))?;
        let mut files: Vec<_> = entries
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "map"))
            .collect();
        files.sort();
        for file in &files {
            let text = std::fs::read_to_string(file).map_err(|e| format!("{}: {e}", file.display()))?;
            let grid = parse_map(&text, file, limits).map_err(|e| e.to_string())?;
            let id = file.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            self.insert(MapEntry::new(id, "bundled", grid));
        }
        Ok(files.len())
    }

    /// Registers `entry` under its id, in place of the revision there was.
    pub fn insert(&self, entry: MapEntry) -> Arc<MapEntry> {
        let entry = Arc::new(entry);
        self.maps.write().unwrap_or_else(|e| e.into_inner()).insert(entry.id.clone(), entry.clone());
        entry
    }

    /// Registers MovingAI `text` as `tenant`'s map `id` (default: from its content).
    /// Uploading the same content again is not an error; other content under a taken id (or a
    /// bundled map's) is.
    pub fn upload(
        &self,
        tenant: &Tenant,
        id: Option<&str>,
        text: &str,
        limits: MapLimits,
        admit: impl FnOnce(&Grid) -> Result<(), ServiceError>,
    ) -> Result<(Arc<MapEntry>, bool), ServiceError> {
        let grid = parse_map(text, Path::new("body"), limits)
            .map_err(|e| ServiceError::Invalid { field: Some("body".into()), message: e.to_string() })?;
        let id = match id {
            Some(id) => {
                check_id(id)?;
                id.to_string()
            }
            None => format!("map-{:016x}", grid.fingerprint()),
        };
        let key = tenant_key(tenant, &id);
        // a bundled map's id is taken for every tenant (its content again is fine)
        let taken = self.get(&id).filter(|m| m.is_shared()).or_else(|| self.get(&key));
        if let Some(old) = taken {
            if old.grid.as_ref() == &grid {
                return Ok((old, false));
            }
            return Err(ServiceError::Duplicate { what: "map", id });
        }
        admit(&grid)?;
        Ok((self.insert(MapEntry::new(key, "uploaded", grid)), true))
    }

    /// Blocks and frees cells of map `from` as `into` (the same key, or a tenant's copy of a
    /// bundled map): a new revision, whose distance fields are computed afresh on demand (the
    /// cache keys fields by revision). Sessions on the map move to the new revision at their
    /// next event. Nothing changes when a cell is refused.
    pub fn update_cells(
        &self,
        MapKeys { from, into }: MapKeys<'_>,
        blocked: &[Cell],
        freed: &[Cell],
    ) -> Result<Arc<MapEntry>, ServiceError> {
        let mut maps = self.maps.write().unwrap_or_else(|e| e.into_inner());
        let old =
            maps.get(from).ok_or_else(|| ServiceError::NotFound { what: "map", id: from.to_string() })?;
        let mut grid = old.grid.as_ref().clone();
        for (list, cells) in [("blocked", blocked), ("freed", freed)] {
            for (i, &c) in cells.iter().enumerate() {
                if !grid.contains(c) {
                    return Err(ServiceError::invalid(
                        format!("{list}[{i}]"),
                        format!("cell {c} is outside the {}x{} map", grid.width(), grid.height()),
                    ));
                }
            }
        }
        if let Some(i) = blocked.iter().position(|c| freed.contains(c)) {
            return Err(ServiceError::invalid(
                format!("blocked[{i}]"),
                format!("cell {} is both blocked and freed", blocked[i]),
            ));
        }
        blocked.iter().for_each(|&c| grid.set(c, false));
        freed.iter().for_each(|&c| grid.set(c, true));
        if grid == *old.grid && from == into {
            return Ok(old.clone());
        }
        let entry = Arc::new(MapEntry::new(into.to_string(), old.source, grid));
        maps.insert(into.to_string(), entry.clone());
        tracing::info!(map = into, revision = %format!("{:016x}", entry.revision()), "map cells changed");
        Ok(entry)
    }

    /// Forgets map `key` (sessions on it keep their entry); false when it was not held.
    pub fn remove(&self, key: &str) -> bool {
        self.maps.write().unwrap_or_else(|e| e.into_inner()).remove(key).is_some()
    }

    pub fn get(&self, id: &str) -> Option<Arc<MapEntry>> {
        self.maps.read().unwrap_or_else(|e| e.into_inner()).get(id).cloned()
    }

    /// Every map's current revision.
    pub fn entries(&self) -> Vec<Arc<MapEntry>> {
        self.maps.read().unwrap_or_else(|e| e.into_inner()).values().cloned().collect()
    }

    /// The maps `tenant` sees: the bundled ones (its copy in place of one it changed) and its
    /// own, by public id.
    pub fn list(&self, tenant: &Tenant) -> Vec<MapInfo> {
        let maps = self.maps.read().unwrap_or_else(|e| e.into_inner());
        let mut seen = BTreeMap::new();
        for m in maps.values().filter(|m| m.visible_to(tenant)) {
            // a tenant's own map (its copy) wins over the bundled one of the same id
            if m.owned_by(tenant) || !seen.contains_key(m.public_id()) {
                seen.insert(m.public_id().to_string(), self.info(m));
            }
        }
        seen.into_values().collect()
    }

    /// What `GET /v1/maps/{id}` says of `entry` (a copy with the bundled map it came from).
    pub fn info(&self, entry: &MapEntry) -> MapInfo {
        let bundled = entry.is_copy().then(|| self.get(entry.public_id())).flatten();
        entry.info(bundled.as_deref())
    }

    /// How many maps `tenant` owns (uploads and copies of bundled maps), and their cells.
    pub fn usage(&self, tenant: &Tenant) -> MapUsage {
        let maps = self.maps.read().unwrap_or_else(|e| e.into_inner());
        let owned = maps.values().filter(|m| m.owned_by(tenant));
        let bytes = |m: &Arc<MapEntry>| map_bytes(m.grid.len());
        owned.fold(MapUsage { maps: 0, bytes: 0 }, |u, m| MapUsage {
            maps: u.maps + 1,
            bytes: u.bytes + bytes(m),
        })
    }

    /// The memory every map held keeps, bundled and uploaded.
    pub fn bytes(&self) -> u64 {
        self.maps.read().unwrap_or_else(|e| e.into_inner()).values().map(|m| map_bytes(m.grid.len())).sum()
    }

    pub fn len(&self) -> usize {
        self.maps.read().unwrap_or_else(|e| e.into_inner()).len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}
