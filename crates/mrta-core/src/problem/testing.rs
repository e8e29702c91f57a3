//! Instances the crate's tests share.

use std::sync::Arc;

use super::{Instance, Preset, generate_instance};
use crate::map::{Connectivity, DistanceCache, RoutingMap, read_map};

/// A scarce fleet: 3 robots for 60 tasks on the bundled rooms map (8-connected), seeded.
pub(crate) fn scarce(seed: u64) -> (Instance, Arc<RoutingMap>, DistanceCache) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../maps/rooms-100-r8.map");
    let routing = Arc::new(RoutingMap::new("rooms", Arc::new(read_map(&path).unwrap()), Connectivity::Eight));
    let cache = DistanceCache::default();
    let mut params = Preset::Basic.params();
    (params.robots, params.tasks) = (3, 60);
    let spec = generate_instance(Preset::Basic, &params, routing.grid(), "map.map", seed).unwrap();
    (Instance::new(spec, &routing, &cache).unwrap(), routing, cache)
}
