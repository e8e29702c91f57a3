//! The occupancy grid: a flat row-major array of passable flags.

use serde::{Deserialize, Serialize};

/// A cell as `[x, y]`: column, row, origin top-left (the MovingAI convention).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(from = "[u32; 2]", into = "[u32; 2]")]
pub struct Cell {
    pub x: u32,
    pub y: u32,
}

impl Cell {
    pub const fn new(x: u32, y: u32) -> Self {
        Self { x, y }
    }
}

impl From<[u32; 2]> for Cell {
    fn from([x, y]: [u32; 2]) -> Self {
        Self { x, y }
    }
}

impl From<Cell> for [u32; 2] {
    fn from(c: Cell) -> Self {
        [c.x, c.y]
    }
}

impl std::fmt::Display for Cell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "[{}, {}]", self.x, self.y)
    }
}

/// Move set on the grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(try_from = "u8", into = "u8")]
pub enum Connectivity {
    /// Straight moves only, cost 1.
    Four,
    /// Straight (1) and diagonal (sqrt 2) moves; a diagonal needs both orthogonal neighbours free.
    #[default]
    Eight,
}

impl TryFrom<u8> for Connectivity {
    type Error = String;
    fn try_from(v: u8) -> Result<Self, String> {
        match v {
            4 => Ok(Self::Four),
            8 => Ok(Self::Eight),
            other => Err(format!("connectivity must be 4 or 8, got {other}")),
        }
    }
}

impl From<Connectivity> for u8 {
    fn from(c: Connectivity) -> u8 {
        match c {
            Connectivity::Four => 4,
            Connectivity::Eight => 8,
        }
    }
}

/// A rectangular grid of passable (`true`) and blocked (`false`) cells.
///
/// ```
/// use mrta_core::map::{Cell, Grid};
/// let g = Grid::from_fn(3, 2, |c| c != Cell::new(1, 0));
/// assert_eq!(g.free_count(), 5);
/// assert!(!g.is_free(Cell::new(1, 0)));
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Grid {
    width: u32,
    height: u32,
    free: Vec<bool>,
}

impl Grid {
    /// A grid with every cell blocked.
    pub fn blocked(width: u32, height: u32) -> Self {
        Self { width, height, free: vec![false; width as usize * height as usize] }
    }

    /// A grid whose cell `c` is free when `f(c)` is true.
    pub fn from_fn(width: u32, height: u32, mut f: impl FnMut(Cell) -> bool) -> Self {
        let mut free = Vec::with_capacity(width as usize * height as usize);
        for y in 0..height {
            for x in 0..width {
                free.push(f(Cell::new(x, y)));
            }
        }
        Self { width, height, free }
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    /// Number of cells, free or not.
    pub fn len(&self) -> usize {
        self.free.len()
    }

    pub fn is_empty(&self) -> bool {
        self.free.is_empty()
    }

    pub fn contains(&self, c: Cell) -> bool {
        c.x < self.width && c.y < self.height
    }

    /// Flat row-major index of a cell inside the grid.
    pub fn index(&self, c: Cell) -> usize {
        c.y as usize * self.width as usize + c.x as usize
    }

    pub fn cell(&self, index: usize) -> Cell {
        let w = self.width as usize;
        Cell::new((index % w) as u32, (index / w) as u32)
    }

    /// False for blocked cells and for cells outside the grid.
    pub fn is_free(&self, c: Cell) -> bool {
        self.contains(c) && self.free[self.index(c)]
    }

    pub fn is_free_index(&self, index: usize) -> bool {
        self.free[index]
    }

    pub fn set(&mut self, c: Cell, free: bool) {
        let i = self.index(c);
        self.free[i] = free;
    }

    pub fn free_count(&self) -> usize {
        self.free.iter().filter(|&&f| f).count()
    }

    /// Free cells in row-major order.
    pub fn free_cells(&self) -> impl Iterator<Item = Cell> + '_ {
        (0..self.free.len()).filter(|&i| self.free[i]).map(|i| self.cell(i))
    }

    /// A 64-bit FNV-1a fingerprint of size and contents, used as the map revision.
    pub fn fingerprint(&self) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |b: u8| {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        };
        self.width.to_le_bytes().into_iter().for_each(&mut eat);
        self.height.to_le_bytes().into_iter().for_each(&mut eat);
        self.free.iter().for_each(|&f| eat(f as u8));
        h
    }

    /// Nearest-neighbour resampling to `width` x `height` (each target cell takes the source
    /// cell under its centre).
    ///
    /// ```
    /// use mrta_core::map::{Cell, Grid};
    /// let g = Grid::from_fn(2, 2, |c| c.x == 0);
    /// let big = g.fit(4, 4);
    /// assert!(big.is_free(Cell::new(1, 3)) && !big.is_free(Cell::new(2, 0)));
    /// ```
    pub fn fit(&self, width: u32, height: u32) -> Grid {
        let sx = self.width as f64 / width as f64;
        let sy = self.height as f64 / height as f64;
        let src = |t: u32, s: f64, n: u32| (((t as f64 + 0.5) * s).floor() as u32).min(n - 1);
        Grid::from_fn(width, height, |c| {
            self.is_free(Cell::new(src(c.x, sx, self.width), src(c.y, sy, self.height)))
        })
    }
}
