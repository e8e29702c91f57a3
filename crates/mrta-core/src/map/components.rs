//! Connected components of free cells.
//!
//! With the MovingAI rule (no corner cutting) a diagonal step is only allowed when both
//! orthogonal neighbours are free, so it can always be replaced by two straight steps: the
//! components are the same for 4- and 8-connectivity.

use super::grid::{Cell, Grid};

/// Component labels of every cell: `None` for blocked cells, else an id in `0..count`.
#[derive(Debug, Clone)]
pub struct Components {
    labels: Vec<Option<u32>>,
    sizes: Vec<usize>,
}

impl Components {
    /// Labels the free cells of `grid` by flood fill.
    ///
    /// ```
    /// use mrta_core::map::{Cell, Components, Grid};
    /// // two free columns split by a wall
    /// let g = Grid::from_fn(3, 2, |c| c.x != 1);
    /// let comps = Components::of(&g);
    /// assert_eq!(comps.count(), 2);
    /// assert!(!comps.connected(Cell::new(0, 0), Cell::new(2, 0), &g));
    /// ```
    pub fn of(grid: &Grid) -> Self {
        let (w, h) = (grid.width() as usize, grid.height() as usize);
        let mut labels = vec![None; grid.len()];
        let mut sizes = Vec::new();
        let mut stack = Vec::new();
        for start in 0..grid.len() {
            if !grid.is_free_index(start) || labels[start].is_some() {
                continue;
            }
            let id = sizes.len() as u32;
            let mut size = 0;
            labels[start] = Some(id);
            stack.push(start);
            while let Some(i) = stack.pop() {
                size += 1;
                let (x, y) = (i % w, i / w);
                let mut visit = |j: usize| {
                    if grid.is_free_index(j) && labels[j].is_none() {
                        labels[j] = Some(id);
                        stack.push(j);
                    }
                };
                if x > 0 {
                    visit(i - 1);
                }
                if x + 1 < w {
                    visit(i + 1);
                }
                if y > 0 {
                    visit(i - w);
                }
                if y + 1 < h {
                    visit(i + w);
                }
            }
            sizes.push(size);
        }
        Self { labels, sizes }
    }

    pub fn count(&self) -> usize {
        self.sizes.len()
    }

    /// Sizes of the components, by id.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    pub fn label(&self, grid: &Grid, c: Cell) -> Option<u32> {
        if grid.contains(c) { self.labels[grid.index(c)] } else { None }
    }

    pub fn connected(&self, a: Cell, b: Cell, grid: &Grid) -> bool {
        matches!((self.label(grid, a), self.label(grid, b)), (Some(x), Some(y)) if x == y)
    }

    /// Id of the largest component (the lowest id among equals), `None` on a map with no free cell.
    pub fn largest(&self) -> Option<u32> {
        let best = self.sizes.iter().copied().max()?;
        self.sizes.iter().position(|&s| s == best).map(|i| i as u32)
    }

    /// Cells of the largest component, row-major.
    pub fn largest_cells(&self, grid: &Grid) -> Vec<Cell> {
        let Some(id) = self.largest() else {
            return Vec::new();
        };
        (0..grid.len()).filter(|&i| self.labels[i] == Some(id)).map(|i| grid.cell(i)).collect()
    }
}
