//! `mrta maps`: inspect, generate and resample MovingAI grid maps, and export a map's
//! all-pairs distance table for the trainer.

use std::path::PathBuf;
use std::sync::Arc;

use clap::{Args, Subcommand};
use mrta_core::map::npy::write_npy;
use mrta_core::map::{
    Components, Connectivity, MapKind, RoutingMap, all_pairs, generate, parse_size, read_map, write_map,
};

use super::{Result, bad, create_dir, progress, write_file};

#[derive(Subcommand)]
pub enum MapsCommand {
    /// Print a map's size, free cells and connected components.
    Show {
        /// MovingAI .map file.
        path: PathBuf,
    },
    /// Generate a map with a seeded generator and write it as a MovingAI file.
    Gen {
        #[command(subcommand)]
        kind: GenKind,
    },
    /// Export the all-pairs distance table over the free cells of a map's largest component,
    /// for the Python trainer: DIR/map.map, DIR/cells.npy (int32 [N, 2], x and y) and
    /// DIR/distances.npy (float32 [N, N], grid cells, inf = unreachable).
    Distances {
        /// MovingAI .map file.
        path: PathBuf,
        /// Resample the map to WIDTHxHEIGHT first (the paper uses 100x100).
        #[arg(long, value_parser = parse_size)]
        fit: Option<(u32, u32)>,
        /// 8 (octile, default) or 4.
        #[arg(long, default_value_t = 8, value_parser = parse_connectivity)]
        connectivity: u8,
        /// Worker threads.
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// Output folder (created if missing).
        #[arg(long, short)]
        out: PathBuf,
    },
    /// Resample a map to a new size by nearest neighbour.
    Fit {
        /// MovingAI .map file.
        path: PathBuf,
        /// Target size, WIDTHxHEIGHT.
        #[arg(long, value_parser = parse_size, default_value = "100x100")]
        fit: (u32, u32),
        /// Output .map file.
        #[arg(long, short)]
        out: PathBuf,
    },
}

#[derive(Args)]
pub struct GenCommon {
    /// Map size, WIDTHxHEIGHT.
    #[arg(long, value_parser = parse_size, default_value = "100x100")]
    size: (u32, u32),
    /// Random seed: the same seed gives the same map.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output .map file.
    #[arg(long, short)]
    out: PathBuf,
}

#[derive(Subcommand)]
pub enum GenKind {
    /// A perfect maze with one-cell walls.
    Maze {
        /// Corridor width in cells.
        #[arg(long, default_value_t = 10)]
        corridor: u32,
        #[command(flatten)]
        common: GenCommon,
    },
    /// A grid of rooms joined by doors.
    Rooms {
        /// Room side in cells.
        #[arg(long, default_value_t = 8)]
        room: u32,
        /// Door width in cells.
        #[arg(long, default_value_t = 2)]
        door: u32,
        /// Probability of a door in each wall beyond those that connect every room.
        #[arg(long, default_value_t = 0.4)]
        extra_doors: f64,
        #[command(flatten)]
        common: GenCommon,
    },
    /// Random obstacles.
    Random {
        /// Fraction of blocked cells.
        #[arg(long, default_value_t = 0.2)]
        density: f64,
        #[command(flatten)]
        common: GenCommon,
    },
    /// City blocks between streets.
    City {
        /// Typical block side in cells.
        #[arg(long, default_value_t = 12)]
        block: u32,
        /// Street width in cells.
        #[arg(long, default_value_t = 3)]
        street: u32,
        #[command(flatten)]
        common: GenCommon,
    },
    /// Warehouse shelves with aisles.
    Warehouse {
        /// Shelf run length in cells.
        #[arg(long, default_value_t = 10)]
        shelf: u32,
        /// Aisle width in cells.
        #[arg(long, default_value_t = 2)]
        aisle: u32,
        #[command(flatten)]
        common: GenCommon,
    },
}

pub fn run(command: MapsCommand) -> Result {
    match command {
        MapsCommand::Show { path } => {
            let grid = read_map(&path).map_err(bad)?;
            let comps = Components::of(&grid);
            let largest = comps.largest().map_or(0, |id| comps.sizes()[id as usize]);
            println!("{}", path.display());
            println!("  size        {} x {} ({} cells)", grid.width(), grid.height(), grid.len());
            println!(
                "  free cells  {} ({:.1}%)",
                grid.free_count(),
                100.0 * grid.free_count() as f64 / grid.len() as f64
            );
            println!("  components  {} (largest: {} cells)", comps.count(), largest);
            Ok(())
        }
        MapsCommand::Distances { path, fit, connectivity, threads, out } => {
            let mut grid = read_map(&path).map_err(bad)?;
            if let Some((w, h)) = fit {
                grid = grid.fit(w, h);
            }
            create_dir(&out)?;
            write_map(&out.join("map.map"), &grid).map_err(bad)?;
            let cells = Components::of(&grid).largest_cells(&grid);
            let conn = Connectivity::try_from(connectivity).map_err(bad)?;
            let map = RoutingMap::new(path.to_string_lossy(), Arc::new(grid), conn);
            let bar = progress(cells.len() as u64, "fields");
            let table = all_pairs(&map, &cells, threads, &|| bar.inc(1));
            bar.finish_and_clear();
            let n = cells.len();
            let xy: Vec<i32> = cells.iter().flat_map(|c| [c.x as i32, c.y as i32]).collect();
            write_file(&out.join("cells.npy"), |w| write_npy(w, &[n, 2], &xy))?;
            write_file(&out.join("distances.npy"), |w| write_npy(w, &[n, n], &table))?;
            eprintln!("wrote {n} cells and a {n}x{n} distance table to {}", out.display());
            Ok(())
        }
        MapsCommand::Fit { path, fit: (w, h), out } => {
            let grid = read_map(&path).map_err(bad)?.fit(w, h);
            write_map(&out, &grid).map_err(bad)?;
            eprintln!("wrote {} ({w}x{h}, {} free cells)", out.display(), grid.free_count());
            Ok(())
        }
        MapsCommand::Gen { kind } => gen_map(kind),
    }
}

fn gen_map(kind: GenKind) -> Result {
    let (kind, common) = match kind {
        GenKind::Maze { corridor, common } => (MapKind::Maze { corridor }, common),
        GenKind::Rooms { room, door, extra_doors, common } => {
            (MapKind::Rooms { room, door, extra_doors }, common)
        }
        GenKind::Random { density, common } => (MapKind::Random { density }, common),
        GenKind::City { block, street, common } => (MapKind::City { block, street }, common),
        GenKind::Warehouse { shelf, aisle, common } => (MapKind::Warehouse { shelf, aisle }, common),
    };
    let (w, h) = common.size;
    kind.validate(w, h).map_err(bad)?;
    let grid = generate(&kind, w, h, common.seed);
    write_map(&common.out, &grid).map_err(bad)?;
    eprintln!(
        "wrote {} ({} {w}x{h}, seed {}, {} free cells)",
        common.out.display(),
        kind.name(),
        common.seed,
        grid.free_count()
    );
    Ok(())
}

fn parse_connectivity(s: &str) -> std::result::Result<u8, String> {
    let v: u8 = s.parse().map_err(|_| format!("connectivity must be 4 or 8, got {s:?}"))?;
    Connectivity::try_from(v).map(|_| v)
}
