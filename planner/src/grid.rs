//! `Grid`: a uniform grid over the world for the tree's positions, so NearestNode and NearNodes
//! (within a radius, or the k nearest) visit the cells around a query instead of every node (no
//! quadratic growth with the tree).
//! Cells and their contents are kept in a fixed order, so queries are deterministic.

use nrb_core::Rect;

#[derive(Debug, Clone)]
pub struct Grid {
    origin: [f64; 2],
    cell: f64,
    cols: usize,
    rows: usize,
    cells: Vec<Vec<usize>>,
}

impl Grid {
    pub fn new(world: &Rect, cell: f64) -> Self {
        let cols = (((world.x[1] - world.x[0]) / cell).ceil() as usize).max(1);
        let rows = (((world.y[1] - world.y[0]) / cell).ceil() as usize).max(1);
        Self {
            origin: [world.x[0], world.y[0]],
            cell,
            cols,
            rows,
            cells: vec![Vec::new(); cols * rows],
        }
    }

    fn coords(&self, p: [f64; 2]) -> (usize, usize) {
        let c = ((p[0] - self.origin[0]) / self.cell)
            .floor()
            .clamp(0.0, (self.cols - 1) as f64) as usize;
        let r = ((p[1] - self.origin[1]) / self.cell)
            .floor()
            .clamp(0.0, (self.rows - 1) as f64) as usize;
        (c, r)
    }

    pub fn insert(&mut self, id: usize, p: [f64; 2]) {
        let (c, r) = self.coords(p);
        let cell = &mut self.cells[r * self.cols + c];
        // Sorted by id: the visiting order never depends on insertion history.
        let at = cell.partition_point(|&x| x < id);
        cell.insert(at, id);
    }

    pub fn remove(&mut self, id: usize, p: [f64; 2]) {
        let (c, r) = self.coords(p);
        let cell = &mut self.cells[r * self.cols + c];
        if let Ok(at) = cell.binary_search(&id) {
            cell.remove(at);
        }
    }

    /// Calls `visit` for every id in the cells within `radius` of `p` (a superset of the ids
    /// within that Euclidean distance), in a fixed order.
    pub fn visit_within(&self, p: [f64; 2], radius: f64, mut visit: impl FnMut(usize)) {
        let reach = (radius / self.cell).ceil() as isize;
        let (c, r) = self.coords(p);
        for dr in -reach..=reach {
            let rr = r as isize + dr;
            if rr < 0 || rr >= self.rows as isize {
                continue;
            }
            for dc in -reach..=reach {
                let cc = c as isize + dc;
                if cc < 0 || cc >= self.cols as isize {
                    continue;
                }
                for &id in &self.cells[rr as usize * self.cols + cc as usize] {
                    visit(id);
                }
            }
        }
    }

    /// The id minimizing `dist(id)` among all ids with a finite one, where `dist(id) ≥` the
    /// Euclidean distance from `p` to the node: [`Grid::k_nearest`] with k = 1. Ties go to the
    /// smaller id.
    pub fn nearest(&self, p: [f64; 2], dist: impl FnMut(usize) -> f64) -> Option<usize> {
        self.k_nearest(p, 1, dist).first().copied()
    }

    /// The `k` ids with the smallest finite `dist(id)`, where `dist(id) ≥` the Euclidean distance
    /// from `p` to the node, sorted by id; ties at the k-th distance go to the smaller ids. Rings of cells are
    /// searched outward until no unvisited cell can hold anything closer than the k-th found.
    pub fn k_nearest(
        &self,
        p: [f64; 2],
        k: usize,
        mut dist: impl FnMut(usize) -> f64,
    ) -> Vec<usize> {
        if k == 0 {
            return Vec::new();
        }
        let (c, r) = self.coords(p);
        // The best found so far, ordered by (distance, id), at most k.
        let mut best: Vec<(f64, usize)> = Vec::with_capacity(k + 1);
        let max_ring = self.cols.max(self.rows) as isize;
        for ring in 0..=max_ring {
            if best.len() == k && best[k - 1].0 < (ring - 1).max(0) as f64 * self.cell {
                break;
            }
            for dr in -ring..=ring {
                for dc in -ring..=ring {
                    if dr.abs() != ring && dc.abs() != ring {
                        continue;
                    }
                    let (rr, cc) = (r as isize + dr, c as isize + dc);
                    if rr < 0 || cc < 0 || rr >= self.rows as isize || cc >= self.cols as isize {
                        continue;
                    }
                    for &id in &self.cells[rr as usize * self.cols + cc as usize] {
                        let d = dist(id);
                        if !d.is_finite() {
                            continue;
                        }
                        let at = best.partition_point(|&(bd, bid)| bd < d || (bd == d && bid < id));
                        if at < k {
                            best.insert(at, (d, id));
                            best.truncate(k);
                        }
                    }
                }
            }
        }
        let mut ids: Vec<usize> = best.into_iter().map(|(_, id)| id).collect();
        ids.sort_unstable();
        ids
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nrb_core::Rng;

    #[test]
    fn nearest_and_within_agree_with_brute_force() {
        let world = Rect {
            x: [-5.0, 5.0],
            y: [-5.0, 5.0],
        };
        let mut g = Grid::new(&world, 0.7);
        let mut rng = Rng::seed_from_u64(1);
        let pts: Vec<[f64; 2]> = (0..300)
            .map(|_| [rng.uniform_in(-5.0, 5.0), rng.uniform_in(-5.0, 5.0)])
            .collect();
        for (i, p) in pts.iter().enumerate() {
            g.insert(i, *p);
        }
        let d = |a: [f64; 2], b: [f64; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
        for _ in 0..200 {
            let q = [rng.uniform_in(-5.0, 5.0), rng.uniform_in(-5.0, 5.0)];
            let brute = (0..pts.len())
                .min_by(|&a, &b| d(pts[a], q).total_cmp(&d(pts[b], q)))
                .unwrap();
            assert_eq!(g.nearest(q, |i| d(pts[i], q)), Some(brute));
            let mut near = Vec::new();
            g.visit_within(q, 1.3, |i| {
                if d(pts[i], q) <= 1.3 {
                    near.push(i)
                }
            });
            near.sort();
            let brute_near: Vec<usize> = (0..pts.len()).filter(|&i| d(pts[i], q) <= 1.3).collect();
            assert_eq!(near, brute_near);
            for k in [1, 7, 30, 300, 400] {
                let mut by_distance: Vec<usize> = (0..pts.len()).collect();
                by_distance.sort_by(|&a, &b| d(pts[a], q).total_cmp(&d(pts[b], q)).then(a.cmp(&b)));
                let mut brute_k: Vec<usize> = by_distance.into_iter().take(k).collect();
                brute_k.sort();
                assert_eq!(g.k_nearest(q, k, |i| d(pts[i], q)), brute_k, "k = {k}");
            }
        }
    }
}
