//! Exact shortest-path distances on the grid.
//!
//! A [`RoutingMap`] is a grid prepared for one connectivity: per cell, a bitmask of the moves
//! allowed from it. [`RoutingMap::field`] computes the one-to-all distance field from a source
//! by Dijkstra over the flat array. There are only two step costs (1 and sqrt 2), so instead of
//! a heap it keeps one FIFO queue per cost: nodes are settled in nondecreasing distance, so
//! each queue is sorted by construction and the next node is the smaller of the two fronts.
//! Every operation is O(1), a node enters each queue at most once, and a field is linear in
//! the number of free cells.
//!
//! [`super::DistanceCache`] (in `cache.rs`) keeps the fields and builds the matrices from them.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::grid::{Cell, Connectivity, Grid};

/// Cost of a diagonal step.
pub const SQRT2: f64 = std::f64::consts::SQRT_2;

/// A grid prepared for path costs under one connectivity.
#[derive(Debug, Clone)]
pub struct RoutingMap {
    pub(super) id: Arc<str>,
    revision: u64,
    connectivity: Connectivity,
    grid: Arc<Grid>,
    /// Bit k set when move k (see [`MOVES`]) is allowed from the cell.
    moves: Vec<u8>,
    offsets: [isize; 8],
}

/// The eight moves as (dx, dy, cost): straight ones first.
const MOVES: [(i32, i32, f64); 8] = [
    (1, 0, 1.0),
    (-1, 0, 1.0),
    (0, 1, 1.0),
    (0, -1, 1.0),
    (1, 1, SQRT2),
    (1, -1, SQRT2),
    (-1, 1, SQRT2),
    (-1, -1, SQRT2),
];

impl RoutingMap {
    /// Prepares `grid` under `id`; the revision is the grid's fingerprint, so a changed grid
    /// registered under the same id never reads stale cached fields.
    pub fn new(id: impl Into<Arc<str>>, grid: Arc<Grid>, connectivity: Connectivity) -> Self {
        let (w, h) = (grid.width() as i64, grid.height() as i64);
        let free =
            |x: i64, y: i64| x >= 0 && y >= 0 && x < w && y < h && grid.is_free_index((y * w + x) as usize);
        let n_moves = match connectivity {
            Connectivity::Four => 4,
            Connectivity::Eight => 8,
        };
        let mut moves = vec![0u8; grid.len()];
        for y in 0..h {
            for x in 0..w {
                if !free(x, y) {
                    continue;
                }
                let mut mask = 0u8;
                for (k, &(dx, dy, _)) in MOVES[..n_moves].iter().enumerate() {
                    let (nx, ny) = (x + dx as i64, y + dy as i64);
                    // No corner cutting: a diagonal needs both orthogonal neighbours free.
                    let ok = free(nx, ny) && (dx == 0 || dy == 0 || (free(nx, y) && free(x, ny)));
                    if ok {
                        mask |= 1 << k;
                    }
                }
                moves[(y * w + x) as usize] = mask;
            }
        }
        let offsets = MOVES.map(|(dx, dy, _)| dy as isize * w as isize + dx as isize);
        let revision = grid.fingerprint();
        Self { id: id.into(), revision, connectivity, grid, moves, offsets }
    }

    pub fn id(&self) -> &str {
        &self.id
    }

    pub fn revision(&self) -> u64 {
        self.revision
    }

    pub fn connectivity(&self) -> Connectivity {
        self.connectivity
    }

    pub fn grid(&self) -> &Arc<Grid> {
        &self.grid
    }

    /// Free-cell neighbours of `c` with their step costs (used by reference searches).
    pub fn neighbours(&self, c: Cell) -> impl Iterator<Item = (Cell, f64)> + '_ {
        let mask = if self.grid.is_free(c) { self.moves[self.grid.index(c)] } else { 0 };
        MOVES.iter().enumerate().filter(move |(k, _)| mask & (1 << k) != 0).map(
            move |(_, &(dx, dy, cost))| (Cell::new((c.x as i32 + dx) as u32, (c.y as i32 + dy) as u32), cost),
        )
    }

    /// A shortest path from `from` to the source of `field` (a field of this map), both ends
    /// included: each step goes to the neighbour whose distance plus the step's cost is the
    /// least, which is the current cell's distance on a shortest path. `None` when the source
    /// cannot be reached from `from`.
    ///
    /// ```
    /// use std::sync::Arc;
    /// use mrta_core::map::{Cell, Connectivity, Grid, RoutingMap};
    /// // a wall at x = 1 with a gap at the bottom row
    /// let map = RoutingMap::new("demo", Arc::new(Grid::from_fn(3, 3, |c| c.x != 1 || c.y == 2)), Connectivity::Four);
    /// let to = map.field(Cell::new(2, 0)).unwrap();
    /// let path = map.route(&to, Cell::new(0, 0)).unwrap();
    /// assert_eq!(path.len(), 7);
    /// assert_eq!((path[0], path[3], path[6]), (Cell::new(0, 0), Cell::new(1, 2), Cell::new(2, 0)));
    /// ```
    pub fn route(&self, field: &DistanceField, from: Cell) -> Option<Vec<Cell>> {
        let mut at = from;
        let mut left = field.get(at)?;
        let mut path = vec![at];
        // a shortest path visits each cell once: the grid's size bounds a walk gone wrong
        while left > 0.0 && path.len() <= self.grid.len() {
            let (next, d) = self
                .neighbours(at)
                .filter_map(|(n, cost)| field.get(n).map(|d| (n, d, d + cost)))
                .min_by(|a, b| a.2.total_cmp(&b.2))
                .map(|(n, d, _)| (n, d))?;
            (at, left) = (next, d);
            path.push(at);
        }
        (left == 0.0).then_some(path)
    }

    /// The exact distance from `source` to every cell; `None` when `source` is not a free cell.
    ///
    /// ```
    /// use std::sync::Arc;
    /// use mrta_core::map::{Cell, Connectivity, Grid, RoutingMap};
    /// // a wall at x = 1 with a gap at the bottom row
    /// let g = Grid::from_fn(3, 3, |c| c.x != 1 || c.y == 2);
    /// let map = RoutingMap::new("demo", Arc::new(g), Connectivity::Eight);
    /// let f = map.field(Cell::new(0, 0)).unwrap();
    /// // around the wall through the gap: no corner cutting, so six straight steps
    /// assert_eq!(f.get(Cell::new(2, 0)), Some(6.0));
    /// // (0,1) -> (1,2) would cut the wall's corner at (1,1): three straight steps
    /// assert_eq!(f.get(Cell::new(1, 2)), Some(3.0));
    /// ```
    pub fn field(&self, source: Cell) -> Option<DistanceField> {
        if !self.grid.is_free(source) {
            return None;
        }
        let n = self.grid.len();
        // Distances are fixed-point integers (see `FIXED_ONE`): integer adds and compares are
        // cheaper than float ones on the hot path, and exact sums make ties exact. A queued but
        // not yet settled distance carries the `TENTATIVE` bit; settling clears it, so a
        // relaxation into a settled node always fails `nd < dist[v]`. Unreached is u64::MAX.
        let mut dist = vec![u64::MAX; n];
        // `straight` holds nodes reached by a straight step, `diagonal` by a diagonal one.
        // Nodes are settled in nondecreasing distance, so each queue is sorted by the distance
        // a node had when queued, and the next node is the smaller of the two fronts (a front
        // improved since then is already settled, shows a smaller key and is skipped). A node
        // enters each queue at most once (a second entry would need a smaller parent distance),
        // so n slots suffice and a push is a store plus a conditional bump: no branch to
        // mispredict.
        // The queues live in a per-thread scratch buffer reused across fields: only slots
        // below a queue's length are ever read, and those were written by this search.
        let mut scratch = QUEUE_SCRATCH.take();
        scratch.resize(scratch.len().max(2 * (n + 1)), 0);
        let (straight, diagonal) = scratch.split_at_mut(n + 1);
        let (mut s_head, mut s_len, mut d_head, mut d_len) = (0usize, 1usize, 0usize, 0usize);
        let s = self.grid.index(source);
        dist[s] = TENTATIVE;
        straight[0] = s as u32;
        let [o0, o1, o2, o3, o4, o5, o6, o7] = self.offsets;
        loop {
            // An empty queue's front is u64::MAX, which no queued distance reaches.
            let s_front = if s_head < s_len { dist[straight[s_head] as usize] } else { u64::MAX };
            let d_front = if d_head < d_len { dist[diagonal[d_head] as usize] } else { u64::MAX };
            if s_front == u64::MAX && d_front == u64::MAX {
                break;
            }
            let u = if d_front < s_front {
                d_head += 1;
                diagonal[d_head - 1]
            } else {
                s_head += 1;
                straight[s_head - 1]
            } as usize;
            let du = dist[u];
            if du & TENTATIVE == 0 {
                continue;
            }
            dist[u] = du & !TENTATIVE;
            let mask = self.moves[u];
            let mut relax = |bit: u8, offset: isize, nd: u64, queue: &mut [u32], len: &mut usize| {
                if mask & bit != 0 {
                    let v = u.wrapping_add_signed(offset);
                    let better = nd < dist[v];
                    dist[v] = if better { nd } else { dist[v] };
                    queue[*len] = v as u32;
                    *len += usize::from(better);
                }
            };
            // du still carries TENTATIVE, so these do too.
            let (one, diag) = (du + FIXED_ONE, du + FIXED_SQRT2);
            relax(1 << 0, o0, one, straight, &mut s_len);
            relax(1 << 1, o1, one, straight, &mut s_len);
            relax(1 << 2, o2, one, straight, &mut s_len);
            relax(1 << 3, o3, one, straight, &mut s_len);
            relax(1 << 4, o4, diag, diagonal, &mut d_len);
            relax(1 << 5, o5, diag, diagonal, &mut d_len);
            relax(1 << 6, o6, diag, diagonal, &mut d_len);
            relax(1 << 7, o7, diag, diagonal, &mut d_len);
        }
        QUEUE_SCRATCH.set(scratch);
        Some(DistanceField { width: self.grid.width(), dist })
    }
}

/// Distances from one source to every cell of the grid (infinite where unreachable).
#[derive(Debug, Clone)]
pub struct DistanceField {
    width: u32,
    /// Fixed-point distances, u64::MAX where unreachable.
    dist: Vec<u64>,
}

/// One cell of distance in the fixed-point representation of fields: 2^36, so a field is exact
/// to about 1e-11 per step and holds distances up to 2^27 cells, far beyond any map accepted.
const FIXED_ONE: u64 = 1 << 36;
/// sqrt 2 in the same representation (rounded).
const FIXED_SQRT2: u64 = 97_184_015_999;
thread_local! {
    /// Queue slots for `RoutingMap::field`, kept between calls on the same thread.
    static QUEUE_SCRATCH: std::cell::Cell<Vec<u32>> = const { std::cell::Cell::new(Vec::new()) };
}

/// Marks a distance that is queued but not settled.
const TENTATIVE: u64 = 1 << 63;

fn from_fixed(d: u64) -> f64 {
    if d == u64::MAX { f64::INFINITY } else { d as f64 / FIXED_ONE as f64 }
}

impl DistanceField {
    /// Distance to `c`, `None` when unreachable (or outside the grid).
    pub fn get(&self, c: Cell) -> Option<f64> {
        if c.x >= self.width {
            return None;
        }
        let i = c.y as usize * self.width as usize + c.x as usize;
        self.dist.get(i).copied().filter(|&d| d != u64::MAX).map(from_fixed)
    }

    /// Heap bytes held, for the cache weigher.
    pub fn bytes(&self) -> usize {
        self.dist.len() * std::mem::size_of::<u64>() + std::mem::size_of::<Self>()
    }
}

/// A dense row-major matrix of distances in grid cells; unreachable pairs are infinite inside
/// and `None` / JSON `null` outside.
#[derive(Debug, Clone, PartialEq)]
pub struct Matrix {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

impl Matrix {
    pub fn from_fn(rows: usize, cols: usize, mut f: impl FnMut(usize, usize) -> Option<f64>) -> Self {
        let mut data = Vec::with_capacity(rows * cols);
        for i in 0..rows {
            for j in 0..cols {
                data.push(f(i, j).unwrap_or(f64::INFINITY));
            }
        }
        Self { rows, cols, data }
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Distance from row item `i` to column item `j`, `None` when unreachable.
    pub fn get(&self, i: usize, j: usize) -> Option<f64> {
        let d = self.data[i * self.cols + j];
        d.is_finite().then_some(d)
    }

    /// Sets the distance from `i` to `j` (`None`: unreachable).
    pub fn set(&mut self, i: usize, j: usize, d: Option<f64>) {
        self.data[i * self.cols + j] = d.unwrap_or(f64::INFINITY);
    }

    /// Replaces row `i` (a robot that moved, say) with `f(j)` for every column.
    pub fn set_row(&mut self, i: usize, mut f: impl FnMut(usize) -> Option<f64>) {
        for j in 0..self.cols {
            self.data[i * self.cols + j] = f(j).unwrap_or(f64::INFINITY);
        }
    }

    /// Rows as nested options: the JSON shape.
    pub fn to_rows(&self) -> Vec<Vec<Option<f64>>> {
        (0..self.rows).map(|i| (0..self.cols).map(|j| self.get(i, j)).collect()).collect()
    }

    /// Builds from nested rows; `Err` names the first ragged row.
    pub fn from_rows(rows: &[Vec<Option<f64>>], cols: usize) -> Result<Self, usize> {
        if let Some(bad) = rows.iter().position(|r| r.len() != cols) {
            return Err(bad);
        }
        Ok(Self::from_fn(rows.len(), cols, |i, j| rows[i][j]))
    }
}

impl Serialize for Matrix {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.to_rows().serialize(s)
    }
}

/// The distance matrices the simulator needs, in grid cells.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DistanceMatrices {
    /// `robot_task[r][t]`: from robot r's start cell to task t.
    pub robot_task: Matrix,
    /// `task_task[i][j]`: from task i to task j.
    pub task_task: Matrix,
}

/// All-pairs distances between `cells` as f32, row-major (`n x n`, infinite where
/// unreachable), computed on `threads` threads; `progress` is called once per finished row.
/// This is the table the Python trainer samples instance distances from.
pub fn all_pairs(map: &RoutingMap, cells: &[Cell], threads: usize, progress: &(dyn Fn() + Sync)) -> Vec<f32> {
    let n = cells.len();
    let mut table = vec![f32::INFINITY; n * n];
    if n == 0 {
        return table;
    }
    let rows_per_chunk = n.div_ceil(threads.max(1));
    std::thread::scope(|scope| {
        for (chunk, rows) in table.chunks_mut(rows_per_chunk * n).enumerate() {
            scope.spawn(move || {
                for (k, row) in rows.chunks_mut(n).enumerate() {
                    if let Some(field) = map.field(cells[chunk * rows_per_chunk + k]) {
                        for (out, &c) in row.iter_mut().zip(cells) {
                            *out = field.get(c).map_or(f32::INFINITY, |d| d as f32);
                        }
                    }
                    progress();
                }
            });
        }
    });
    table
}

/// JSON shape of [`DistanceMatrices`], checked for shape by the instance validator.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DistanceRows {
    pub robot_task: Vec<Vec<Option<f64>>>,
    pub task_task: Vec<Vec<Option<f64>>>,
}

/// One point-to-point search with `pathfinding::astar` (octile heuristic): the independent
/// reference the tests and benchmarks compare fields against. Costs are fixed-point (1e-9
/// cells) because astar needs an ordered cost type.
pub fn astar_distance(map: &RoutingMap, from: Cell, to: Cell) -> Option<f64> {
    const UNIT: f64 = 1e9;
    if !map.grid().is_free(from) || !map.grid().is_free(to) {
        return None;
    }
    let heuristic = |c: &Cell| -> u64 {
        let (dx, dy) = (c.x.abs_diff(to.x) as f64, c.y.abs_diff(to.y) as f64);
        let h = match map.connectivity() {
            Connectivity::Four => dx + dy,
            Connectivity::Eight => dx.max(dy) + (SQRT2 - 1.0) * dx.min(dy),
        };
        // Rounded down so it never overestimates the fixed-point cost.
        (h * UNIT * (1.0 - 1e-12)).floor() as u64
    };
    let successors =
        |c: &Cell| map.neighbours(*c).map(|(n, cost)| (n, (cost * UNIT).round() as u64)).collect::<Vec<_>>();
    pathfinding::directed::astar::astar(&from, successors, heuristic, |c| *c == to)
        .map(|(_, cost)| cost as f64 / UNIT)
}
