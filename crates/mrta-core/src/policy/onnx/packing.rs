//! The packed task order and the cached edge terms kept in it.
//!
//! Tasks are fed to the node graph in a packed order: the pending ones first, and the edge
//! tensors cover only those (the first `live` positions). Tasks that are no longer pending have
//! no edges, so the model gives the same logits (a sidecar test checks it) for work that shrinks
//! as the episode goes on. When a task stops being pending it swaps places with the last
//! pending one, in the order and in every cached term alike. Each term tensor is `[C, R, T]` (a
//! name with `_rt_`) or `[C, T, R]` (`_tr_`), its task axis in packed positions.

use crate::graph::{EDGE_FEATURES, GraphFeatures, robot_feature_count, task_feature_count};

/// How a cached edge-term tensor is laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum TermLayout {
    /// [C, R, T]
    RobotMajor,
    /// [C, T, R]
    TaskMajor,
}

impl TermLayout {
    pub fn of(name: &str) -> Option<Self> {
        if name.contains("_rt_") {
            Some(Self::RobotMajor)
        } else if name.contains("_tr_") {
            Some(Self::TaskMajor)
        } else {
            None
        }
    }
}

/// One edge-term tensor of the current episode, tasks in packed order.
#[derive(Debug, Clone)]
pub(super) struct Term {
    pub name: String,
    pub layout: TermLayout,
    pub channels: usize,
    /// [C, R, T] or [C, T, R] over every task
    data: Vec<f32>,
}

impl Term {
    pub fn new(name: &str, layout: TermLayout) -> Self {
        Self { name: name.to_string(), layout, channels: 0, data: Vec::new() }
    }

    /// Index of (channel, robot row, packed position) in `data`.
    fn at(&self, ch: usize, row: usize, pos: usize, (robots, tasks): (usize, usize)) -> usize {
        match self.layout {
            TermLayout::RobotMajor => (ch * robots + row) * tasks + pos,
            TermLayout::TaskMajor => (ch * tasks + pos) * robots + row,
        }
    }

    /// Stores the edge graph's output for the robot rows `rows` (`out` is `[C, n, T]` or
    /// `[C, T, n]` with tasks in index order) at the packed positions of the live tasks.
    pub fn store_rows(
        &mut self,
        out: &[f32],
        channels: usize,
        rows: &[usize],
        (robots, tasks): (usize, usize),
        k: &Packing,
    ) {
        if self.channels != channels || self.data.len() != channels * robots * tasks {
            self.channels = channels;
            self.data = vec![0.0; channels * robots * tasks];
        }
        let n = rows.len();
        for ch in 0..channels {
            for (j, &r) in rows.iter().enumerate() {
                for (pos, &task) in k.order[..k.live].iter().enumerate() {
                    let from = match self.layout {
                        TermLayout::RobotMajor => (ch * n + j) * tasks + task,
                        TermLayout::TaskMajor => (ch * tasks + task) * n + j,
                    };
                    let to = self.at(ch, r, pos, (robots, tasks));
                    self.data[to] = out[from];
                }
            }
        }
    }

    /// Swaps packed positions `a` and `b` in every channel and row.
    fn swap(&mut self, a: usize, b: usize, shape: (usize, usize)) {
        for ch in 0..self.channels {
            for row in 0..shape.0 {
                let (i, j) = (self.at(ch, row, a, shape), self.at(ch, row, b, shape));
                self.data.swap(i, j);
            }
        }
    }

    /// The node graph's input: the first `live` packed positions, `[C, R, live]` or
    /// `[C, live, R]`, appended to `out`.
    pub fn pack(&self, live: usize, (robots, tasks): (usize, usize), out: &mut Vec<f32>) {
        for ch in 0..self.channels {
            match self.layout {
                TermLayout::RobotMajor => {
                    for row in 0..robots {
                        let at = (ch * robots + row) * tasks;
                        out.extend_from_slice(&self.data[at..at + live]);
                    }
                }
                TermLayout::TaskMajor => {
                    let at = ch * tasks * robots;
                    out.extend_from_slice(&self.data[at..at + live * robots]);
                }
            }
        }
    }
}

/// The packed task order of the current episode.
#[derive(Debug, Default)]
pub(super) struct Packing {
    /// Packed position -> task; the first `live` are the pending tasks.
    pub order: Vec<usize>,
    /// Task -> packed position.
    pos: Vec<usize>,
    pub live: usize,
}

impl Packing {
    /// A fresh order: the pending tasks first, each part in index order.
    pub fn reorder(&mut self, pending: &[bool]) {
        let n = pending.len();
        self.order = (0..n).filter(|&t| pending[t]).chain((0..n).filter(|&t| !pending[t])).collect();
        self.live = pending.iter().filter(|&&p| p).count();
        self.pos = vec![0; n];
        for (i, &task) in self.order.iter().enumerate() {
            self.pos[task] = i;
        }
    }

    /// `task` stopped being pending: it swaps places with the last pending task, in the order
    /// and in `terms`. A task already out of the live part is left where it is.
    pub fn remove(&mut self, task: usize, terms: &mut [Term], shape: (usize, usize)) {
        let i = self.pos[task];
        if i >= self.live {
            return;
        }
        let last = self.live - 1;
        self.order.swap(i, last);
        self.pos[self.order[i]] = i;
        self.pos[self.order[last]] = last;
        self.live -= 1;
        for term in terms {
            term.swap(i, last, shape);
        }
    }

    /// Every task's features `[T, F]`, in packed order, appended to `out`.
    pub fn task_x(&self, f: &GraphFeatures, payload_types: usize, out: &mut Vec<f32>) {
        let ft = task_feature_count(payload_types);
        debug_assert_eq!(f.robot_x.len(), f.robots * robot_feature_count(payload_types));
        for &task in &self.order {
            out.extend_from_slice(&f.task_x[task * ft..(task + 1) * ft]);
        }
    }

    /// Every task's action mask `[T]`, in packed order.
    pub fn action_mask(&self, f: &GraphFeatures, out: &mut Vec<bool>) {
        out.extend(self.order.iter().map(|&task| f.action_mask[task]));
    }

    /// The live tasks' edge attributes `[R, live, E]`.
    pub fn edge_x(&self, f: &GraphFeatures, out: &mut Vec<f32>) {
        for row in 0..f.robots {
            for &task in &self.order[..self.live] {
                let i = row * f.tasks + task;
                out.extend_from_slice(&f.edge_x[i * EDGE_FEATURES..(i + 1) * EDGE_FEATURES]);
            }
        }
    }

    /// The live tasks' edge mask `[R, live]`.
    pub fn edge_mask(&self, f: &GraphFeatures, out: &mut Vec<bool>) {
        for row in 0..f.robots {
            out.extend(self.order[..self.live].iter().map(|&task| f.edge_mask[row * f.tasks + task]));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SHAPE: (usize, usize) = (2, 5);
    const CHANNELS: usize = 3;

    /// A value naming its channel, robot and task.
    fn value(ch: usize, robot: usize, task: usize) -> f32 {
        (100 * ch + 10 * robot + task) as f32
    }

    /// The edge graph's output for `rows`, tasks in index order.
    fn output(layout: TermLayout, rows: &[usize]) -> Vec<f32> {
        let (n, t) = (rows.len(), SHAPE.1);
        let mut out = vec![0.0; CHANNELS * n * t];
        for ch in 0..CHANNELS {
            for (j, &r) in rows.iter().enumerate() {
                for task in 0..t {
                    let i = match layout {
                        TermLayout::RobotMajor => (ch * n + j) * t + task,
                        TermLayout::TaskMajor => (ch * t + task) * n + j,
                    };
                    out[i] = value(ch, r, task);
                }
            }
        }
        out
    }

    /// What `pack` must give: each live task's values at its packed position.
    fn expected(layout: TermLayout, k: &Packing) -> Vec<f32> {
        let mut want = Vec::new();
        for ch in 0..CHANNELS {
            match layout {
                TermLayout::RobotMajor => {
                    for r in 0..SHAPE.0 {
                        want.extend(k.order[..k.live].iter().map(|&t| value(ch, r, t)));
                    }
                }
                TermLayout::TaskMajor => {
                    for &t in &k.order[..k.live] {
                        want.extend((0..SHAPE.0).map(|r| value(ch, r, t)));
                    }
                }
            }
        }
        want
    }

    fn packed(term: &Term, k: &Packing) -> Vec<f32> {
        let mut out = Vec::new();
        term.pack(k.live, SHAPE, &mut out);
        out
    }

    #[test]
    fn a_fresh_order_puts_pending_tasks_first() {
        let mut k = Packing::default();
        k.reorder(&[false, true, false, true, true]);
        assert_eq!((k.order.as_slice(), k.live), (&[1, 3, 4, 0, 2][..], 3));
        for (i, &t) in k.order.iter().enumerate() {
            assert_eq!(k.pos[t], i);
        }
    }

    #[test]
    fn stored_rows_pack_in_packed_order_for_both_layouts() {
        for layout in [TermLayout::RobotMajor, TermLayout::TaskMajor] {
            let mut k = Packing::default();
            k.reorder(&[true, false, true, true, true]);
            let mut term = Term::new("t", layout);
            term.store_rows(&output(layout, &[0, 1]), CHANNELS, &[0, 1], SHAPE, &k);
            assert_eq!(packed(&term, &k), expected(layout, &k), "{layout:?}");
        }
    }

    #[test]
    fn removed_tasks_swap_with_the_last_pending_one_in_the_terms_too() {
        for layout in [TermLayout::RobotMajor, TermLayout::TaskMajor] {
            let mut k = Packing::default();
            k.reorder(&[true; 5]);
            let mut terms = vec![Term::new("t", layout)];
            terms[0].store_rows(&output(layout, &[0, 1]), CHANNELS, &[0, 1], SHAPE, &k);
            k.remove(1, &mut terms, SHAPE);
            k.remove(4, &mut terms, SHAPE);
            // already removed: nothing moves
            k.remove(1, &mut terms, SHAPE);
            assert_eq!((k.order.as_slice(), k.live), (&[0, 3, 2, 4, 1][..], 3));
            assert_eq!(packed(&terms[0], &k), expected(layout, &k), "{layout:?}");
            // only one robot moved: its row is rewritten, the other keeps its cached terms
            terms[0].store_rows(&output(layout, &[1]), CHANNELS, &[1], SHAPE, &k);
            assert_eq!(packed(&terms[0], &k), expected(layout, &k), "{layout:?}");
        }
    }
}
