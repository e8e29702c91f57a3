//! Grid maps: the grid itself, MovingAI files, generators, components and exact distances.

mod cache;
mod components;
pub mod distance;
mod generate;
mod grid;
mod movingai;
pub mod npy;

pub use cache::{CacheStats, DEFAULT_CACHE_BYTES, DistanceCache};
pub use components::Components;
pub use distance::{DistanceField, DistanceMatrices, Matrix, RoutingMap, all_pairs, astar_distance};
pub use generate::{MapKind, generate};
pub use grid::{Cell, Connectivity, Grid};
pub use movingai::{MapError, MapLimits, parse_map, read_map, read_map_with, to_movingai, write_map};

/// Parses `WxH` (as in `--fit 100x100`).
///
/// ```
/// assert_eq!(mrta_core::map::parse_size("100x64"), Ok((100, 64)));
/// assert!(mrta_core::map::parse_size("100").is_err());
/// ```
pub fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let bad = || format!("size must look like WIDTHxHEIGHT (e.g. 100x100), got {s:?}");
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let (w, h): (u32, u32) = (w.trim().parse().map_err(|_| bad())?, h.trim().parse().map_err(|_| bad())?);
    if w == 0 || h == 0 || w > movingai::DEFAULT_MAX_SIDE || h > movingai::DEFAULT_MAX_SIDE {
        return Err(format!("size {w}x{h} must be between 1x1 and {0}x{0}", movingai::DEFAULT_MAX_SIDE));
    }
    Ok((w, h))
}
