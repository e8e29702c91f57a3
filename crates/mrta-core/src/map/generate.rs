//! Seeded map generators. Same kind, size and seed give the same grid on every platform
//! (ChaCha8 as the random source).

use rand::seq::IndexedRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::grid::{Cell, Grid};

/// What to generate, with each kind's own parameters.
#[derive(Debug, Clone, PartialEq)]
pub enum MapKind {
    /// A perfect maze (one path between any two points) with corridors `corridor` cells wide
    /// and walls one cell thick, carved by a randomised depth-first search.
    Maze { corridor: u32 },
    /// A grid of `room` x `room` rooms with one-cell walls. Rooms joined by a random spanning
    /// tree always get a door `door` cells wide; every other wall gets one with probability
    /// `extra_doors`.
    Rooms { room: u32, door: u32, extra_doors: f64 },
    /// Each cell blocked independently with probability `density`.
    Random { density: f64 },
    /// City blocks about `block` cells wide between streets `street` cells wide; a block is a
    /// park, one building, or split into buildings by one-cell alleys.
    City { block: u32, street: u32 },
    /// Warehouse shelves: rows of back-to-back shelves two cells deep and `shelf` cells long,
    /// with `aisle`-wide aisles between rows and cross aisles between shelf runs.
    Warehouse { shelf: u32, aisle: u32 },
}

impl MapKind {
    /// Short name used in file names and messages.
    pub fn name(&self) -> &'static str {
        match self {
            MapKind::Maze { .. } => "maze",
            MapKind::Rooms { .. } => "rooms",
            MapKind::Random { .. } => "random",
            MapKind::City { .. } => "city",
            MapKind::Warehouse { .. } => "warehouse",
        }
    }

    /// Checks parameters against the size; the message names the parameter.
    pub fn validate(&self, width: u32, height: u32) -> Result<(), String> {
        let side = width.min(height);
        let check = |ok: bool, msg: String| if ok { Ok(()) } else { Err(msg) };
        check(width >= 3 && height >= 3, format!("map size {width}x{height} is too small (at least 3x3)"))?;
        match *self {
            MapKind::Maze { corridor } => check(
                corridor >= 1 && 2 * corridor + 3 <= side,
                format!(
                    "corridor {corridor} must be at least 1 and leave room for two corridors in {side} cells"
                ),
            ),
            MapKind::Rooms { room, door, extra_doors } => {
                check(
                    room >= 1 && 2 * room + 3 <= side,
                    format!("room {room} must be at least 1 and fit twice in {side} cells"),
                )?;
                check(
                    door >= 1 && door <= room,
                    format!("door {door} must be between 1 and the room size {room}"),
                )?;
                check(
                    (0.0..=1.0).contains(&extra_doors),
                    format!("extra-doors {extra_doors} must be a probability in [0, 1]"),
                )
            }
            MapKind::Random { density } => {
                check((0.0..1.0).contains(&density), format!("density {density} must be in [0, 1)"))
            }
            MapKind::City { block, street } => check(
                block >= 3 && street >= 1 && block + 2 * street <= side,
                format!(
                    "block {block} must be at least 3 and street {street} at least 1, and one block with its streets must fit in {side} cells"
                ),
            ),
            MapKind::Warehouse { shelf, aisle } => check(
                shelf >= 1 && aisle >= 1 && shelf + 2 * aisle <= side && 2 + 2 * aisle <= side,
                format!("shelf {shelf} and aisle {aisle} must be at least 1 and fit in {side} cells"),
            ),
        }
    }
}

/// Generates a `width` x `height` grid; call [`MapKind::validate`] first.
///
/// ```
/// use mrta_core::map::{generate, Components, MapKind};
/// let g = generate(&MapKind::Maze { corridor: 3 }, 30, 30, 7);
/// assert_eq!(g, generate(&MapKind::Maze { corridor: 3 }, 30, 30, 7));
/// assert_eq!(Components::of(&g).count(), 1);
/// ```
pub fn generate(kind: &MapKind, width: u32, height: u32, seed: u64) -> Grid {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    match *kind {
        MapKind::Maze { corridor } => maze(width, height, corridor, &mut rng),
        MapKind::Rooms { room, door, extra_doors } => rooms(width, height, room, door, extra_doors, &mut rng),
        MapKind::Random { density } => Grid::from_fn(width, height, |_| !rng.random_bool(density)),
        MapKind::City { block, street } => city(width, height, block, street, &mut rng),
        MapKind::Warehouse { shelf, aisle } => warehouse(width, height, shelf, aisle, &mut rng),
    }
}

fn fill(g: &mut Grid, x0: u32, y0: u32, w: u32, h: u32, free: bool) {
    for y in y0..(y0 + h).min(g.height()) {
        for x in x0..(x0 + w).min(g.width()) {
            g.set(Cell::new(x, y), free);
        }
    }
}

/// Cells of side `size` laid at pitch `size + 1` from 1, with one-cell walls between them: the
/// shared layout of mazes and rooms. Returns (columns, rows).
fn cell_layout(width: u32, height: u32, size: u32) -> (u32, u32) {
    ((width - 1) / (size + 1), (height - 1) / (size + 1))
}

/// A random spanning tree over an `nx` x `ny` lattice of cells (iterative randomised DFS),
/// as the list of joined pairs.
fn spanning_tree(nx: u32, ny: u32, rng: &mut ChaCha8Rng) -> Vec<((u32, u32), (u32, u32))> {
    let mut seen = vec![false; (nx * ny) as usize];
    let mut stack = vec![(0u32, 0u32)];
    let mut joins = Vec::new();
    seen[0] = true;
    while let Some(&(cx, cy)) = stack.last() {
        let mut next = Vec::with_capacity(4);
        if cx > 0 {
            next.push((cx - 1, cy));
        }
        if cx + 1 < nx {
            next.push((cx + 1, cy));
        }
        if cy > 0 {
            next.push((cx, cy - 1));
        }
        if cy + 1 < ny {
            next.push((cx, cy + 1));
        }
        next.retain(|&(x, y)| !seen[(y * nx + x) as usize]);
        match next.choose(rng) {
            Some(&n) => {
                seen[(n.1 * nx + n.0) as usize] = true;
                joins.push(((cx, cy), n));
                stack.push(n);
            }
            None => {
                stack.pop();
            }
        }
    }
    joins
}

/// Opens `len` cells of the wall between lattice cells `a` and `b` (side `size`), starting
/// `offset` cells along it.
fn open_wall(g: &mut Grid, a: (u32, u32), b: (u32, u32), size: u32, offset: u32, len: u32) {
    let p = size + 1;
    let (lo, hi) = (a.min(b), a.max(b));
    if lo.1 == hi.1 {
        // horizontal neighbours: the wall is the column at x = 1 + hi.x * p - 1
        fill(g, hi.0 * p, 1 + lo.1 * p + offset, 1, len, true);
    } else {
        fill(g, 1 + lo.0 * p + offset, hi.1 * p, len, 1, true);
    }
}

fn maze(width: u32, height: u32, corridor: u32, rng: &mut ChaCha8Rng) -> Grid {
    let mut g = Grid::blocked(width, height);
    let (nx, ny) = cell_layout(width, height, corridor);
    let p = corridor + 1;
    for cy in 0..ny {
        for cx in 0..nx {
            fill(&mut g, 1 + cx * p, 1 + cy * p, corridor, corridor, true);
        }
    }
    for (a, b) in spanning_tree(nx, ny, rng) {
        open_wall(&mut g, a, b, corridor, 0, corridor);
    }
    g
}

fn rooms(width: u32, height: u32, room: u32, door: u32, extra: f64, rng: &mut ChaCha8Rng) -> Grid {
    let mut g = Grid::blocked(width, height);
    let (nx, ny) = cell_layout(width, height, room);
    let p = room + 1;
    for cy in 0..ny {
        for cx in 0..nx {
            fill(&mut g, 1 + cx * p, 1 + cy * p, room, room, true);
        }
    }
    let tree = spanning_tree(nx, ny, rng);
    let mut walls = Vec::new();
    for cy in 0..ny {
        for cx in 0..nx {
            if cx + 1 < nx {
                walls.push(((cx, cy), (cx + 1, cy)));
            }
            if cy + 1 < ny {
                walls.push(((cx, cy), (cx, cy + 1)));
            }
        }
    }
    for (a, b) in walls {
        let in_tree = tree.iter().any(|&(u, v)| (u, v) == (a, b) || (v, u) == (a, b));
        if in_tree || rng.random_bool(extra) {
            let offset = rng.random_range(0..=room - door);
            open_wall(&mut g, a, b, room, offset, door);
        }
    }
    g
}

/// Splits `len` cells into alternating street / block spans: streets `street` wide, blocks
/// `block` +- a third. Returns the block spans as (start, length).
fn city_spans(len: u32, block: u32, street: u32, rng: &mut ChaCha8Rng) -> Vec<(u32, u32)> {
    let mut spans = Vec::new();
    let mut at = street;
    let jitter = block / 3;
    while at < len {
        let b = block - jitter + rng.random_range(0..=2 * jitter);
        let b = b.min(len - at);
        if b >= 2 {
            spans.push((at, b));
        }
        at += b + street;
    }
    spans
}

fn city(width: u32, height: u32, block: u32, street: u32, rng: &mut ChaCha8Rng) -> Grid {
    let mut g = Grid::from_fn(width, height, |_| true);
    let cols = city_spans(width, block, street, rng);
    let rows = city_spans(height, block, street, rng);
    for &(y, h) in &rows {
        for &(x, w) in &cols {
            match rng.random_range(0..10) {
                // a park: open, with a few trees
                0 => {
                    for _ in 0..(w * h / 12) {
                        g.set(Cell::new(x + rng.random_range(0..w), y + rng.random_range(0..h)), false);
                    }
                }
                // one building
                1..=4 => fill(&mut g, x, y, w, h, false),
                // buildings split by an alley in each direction that fits
                _ => {
                    fill(&mut g, x, y, w, h, false);
                    if w >= 5 {
                        fill(&mut g, x + rng.random_range(2..w - 2), y, 1, h, true);
                    }
                    if h >= 5 {
                        fill(&mut g, x, y + rng.random_range(2..h - 2), w, 1, true);
                    }
                }
            }
        }
    }
    g
}

fn warehouse(width: u32, height: u32, shelf: u32, aisle: u32, rng: &mut ChaCha8Rng) -> Grid {
    let mut g = Grid::from_fn(width, height, |_| true);
    // Outer wall, then a free border `aisle` wide for the cross traffic and the docks.
    fill(&mut g, 0, 0, width, 1, false);
    fill(&mut g, 0, height - 1, width, 1, false);
    fill(&mut g, 0, 0, 1, height, false);
    fill(&mut g, width - 1, 0, 1, height, false);
    let margin = 1 + aisle;
    let mut y = margin;
    while y + 2 + margin <= height {
        let mut x = margin;
        while x + shelf + margin <= width {
            // Occasionally a shelf run is missing (a staging area).
            if !rng.random_bool(0.05) {
                fill(&mut g, x, y, shelf, 2, false);
            }
            x += shelf + aisle;
        }
        y += 2 + aisle;
    }
    g
}
