//! A uniform grid over a point cloud for nearest-neighbour and fixed-radius
//! queries: ICP pairs ~20k source points with ~20k target points every
//! iteration and the skeleton's contraction queries a ball around every point,
//! which brute force (O(N·M)) cannot do in time. A dense grid bucketed by a
//! counting sort is enough for clouds this size (a vessel's surface or lumen
//! in a few tens of millimetres) and needs no dependency.

use nalgebra::{Point3, Vector3};

/// Most cells a grid allocates; a wider request is served by larger cells.
const MAX_CELLS: usize = 1 << 24;

/// Points bucketed into cubic cells of side `cell_m`, stored cell by cell.
pub(crate) struct PointGrid {
    origin: Point3<f64>,
    cell_m: f64,
    dims: [usize; 3],
    /// `start[c]..start[c + 1]` are the points of cell `c` in `points`/`index`.
    start: Vec<u32>,
    points: Vec<Point3<f64>>,
    /// The index of each stored point in the cloud the grid was built from.
    index: Vec<u32>,
}

impl PointGrid {
    /// A grid of cells of about `cell_m` (more when the bounding box would
    /// need more than `MAX_CELLS` cells). `None` when the cloud is empty, has
    /// non-finite coordinates or more than `u32::MAX` points, or `cell_m` is
    /// not positive.
    pub(crate) fn new(points: &[Point3<f64>], cell_m: f64) -> Option<PointGrid> {
        if points.is_empty() || points.len() >= u32::MAX as usize || !(cell_m > 0.0 && cell_m.is_finite()) {
            return None;
        }
        let (lo, hi) = bounds(points)?;
        let extent = hi - lo;
        let mut cell = cell_m;
        let cells_for =
            |c: f64| -> [usize; 3] { [0, 1, 2].map(|d| ((extent[d] / c).floor() as usize).saturating_add(1)) };
        let mut dims = cells_for(cell);
        while dims.iter().try_fold(1usize, |acc, &n| acc.checked_mul(n)).is_none_or(|n| n > MAX_CELLS) {
            cell *= 1.5;
            dims = cells_for(cell);
        }
        let n_cells = dims[0] * dims[1] * dims[2];
        let mut grid = PointGrid {
            origin: lo,
            cell_m: cell,
            dims,
            start: vec![0; n_cells + 1],
            points: Vec::with_capacity(points.len()),
            index: Vec::with_capacity(points.len()),
        };
        // Counting sort by cell.
        let cell_of: Vec<usize> = points.iter().map(|p| grid.cell_of_inside(p)).collect();
        for &c in &cell_of {
            grid.start[c + 1] += 1;
        }
        for c in 0..n_cells {
            grid.start[c + 1] += grid.start[c];
        }
        let mut fill = grid.start.clone();
        let mut slot = vec![0u32; points.len()];
        for (i, &c) in cell_of.iter().enumerate() {
            slot[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        for &i in &slot {
            grid.points.push(points[i as usize]);
            grid.index.push(i);
        }
        Some(grid)
    }

    /// A grid for nearest-neighbour search, its cells shrunk from
    /// [`auto_cell`] until the non-empty ones hold a few points each (a
    /// surface fills few of the cells of its bounding box, so a cell sized
    /// for the box would hold hundreds of its points).
    pub(crate) fn for_search(points: &[Point3<f64>]) -> Option<PointGrid> {
        let mut cell = auto_cell(points);
        for _ in 0..4 {
            let g = PointGrid::new(points, cell)?;
            let occupancy = points.len() as f64 / g.cells().count().max(1) as f64;
            if occupancy <= 6.0 {
                return Some(g);
            }
            // A surface's occupancy goes with the square of the cell.
            cell *= (3.0 / occupancy).sqrt();
        }
        PointGrid::new(points, cell)
    }

    /// The cell side actually used.
    pub(crate) fn cell_m(&self) -> f64 {
        self.cell_m
    }

    /// Integer cell coordinates of `p` (possibly outside the grid).
    fn coords(&self, p: &Point3<f64>) -> [i64; 3] {
        let g = (p - self.origin) / self.cell_m;
        [g.x, g.y, g.z].map(|x| x.floor().clamp(i64::MIN as f64 / 4.0, i64::MAX as f64 / 4.0) as i64)
    }

    /// The cell of a point of the cloud (inside the bounds by construction).
    fn cell_of_inside(&self, p: &Point3<f64>) -> usize {
        let c = self.coords(p);
        let [i, j, k] = [0, 1, 2].map(|d| c[d].clamp(0, self.dims[d] as i64 - 1) as usize);
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    fn cell_range(&self, i: i64, j: i64, k: i64) -> std::ops::Range<usize> {
        let c = i as usize + self.dims[0] * (j as usize + self.dims[1] * k as usize);
        self.start[c] as usize..self.start[c + 1] as usize
    }

    /// The nearest point of the cloud to `q` no farther than `max_m`, as its
    /// index in the original cloud and its squared distance. Searches rings of
    /// cells outward and stops once no unvisited cell can hold a nearer point.
    pub(crate) fn nearest(&self, q: &Point3<f64>, max_m: f64) -> Option<(usize, f64)> {
        if !q.coords.iter().all(|x| x.is_finite()) {
            return None;
        }
        let c = self.coords(q);
        let hi = [0, 1, 2].map(|d| self.dims[d] as i64 - 1);
        // Chebyshev distance (in cells) from the query's cell to the grid.
        let r0 = (0..3).map(|d| (-c[d]).max(c[d] - hi[d]).max(0)).max().unwrap_or(0);
        let r_max = (0..3).map(|d| (c[d]).max(hi[d] - c[d]).max(0)).max().unwrap_or(0);
        let mut best: Option<(usize, f64)> = None;
        let max2 = max_m * max_m;
        let mut r = r0;
        while r <= r_max {
            // Points in rings beyond r are at least r * cell away from q.
            let bound = (r as f64 - 1.0).max(0.0) * self.cell_m;
            if bound * bound > max2 || best.is_some_and(|(_, d2)| d2 <= bound * bound) {
                break;
            }
            let lo_k = (c[2] - r).max(0);
            let hi_k = (c[2] + r).min(hi[2]);
            let lo_j = (c[1] - r).max(0);
            let hi_j = (c[1] + r).min(hi[1]);
            for k in lo_k..=hi_k {
                for j in lo_j..=hi_j {
                    let on_shell = (k - c[2]).abs() == r || (j - c[1]).abs() == r;
                    let mut visit = |i: i64| {
                        if i < 0 || i > hi[0] {
                            return;
                        }
                        for s in self.cell_range(i, j, k) {
                            let d2 = (self.points[s] - q).norm_squared();
                            if d2 <= max2 && best.is_none_or(|(_, b)| d2 < b) {
                                best = Some((self.index[s] as usize, d2));
                            }
                        }
                    };
                    if on_shell {
                        for i in (c[0] - r).max(0)..=(c[0] + r).min(hi[0]) {
                            visit(i);
                        }
                    } else {
                        visit(c[0] - r);
                        if r > 0 {
                            visit(c[0] + r);
                        }
                    }
                }
            }
            r += 1;
        }
        best
    }

    /// Calls `f(original index, point, squared distance)` for every point
    /// within `radius_m` of `q`.
    pub(crate) fn for_each_within(&self, q: &Point3<f64>, radius_m: f64, mut f: impl FnMut(usize, &Point3<f64>, f64)) {
        if radius_m.is_nan() || radius_m < 0.0 || !q.coords.iter().all(|x| x.is_finite()) {
            return;
        }
        let r2 = radius_m * radius_m;
        let lo = self.coords(&(q - Vector3::repeat(radius_m)));
        let hi = self.coords(&(q + Vector3::repeat(radius_m)));
        let lo = [0, 1, 2].map(|d| lo[d].max(0));
        let hi = [0, 1, 2].map(|d| hi[d].min(self.dims[d] as i64 - 1));
        for k in lo[2]..=hi[2] {
            for j in lo[1]..=hi[1] {
                for i in lo[0]..=hi[0] {
                    for s in self.cell_range(i, j, k) {
                        let d2 = (self.points[s] - q).norm_squared();
                        if d2 <= r2 {
                            f(self.index[s] as usize, &self.points[s], d2);
                        }
                    }
                }
            }
        }
    }

    /// The non-empty cells: for each, the original indices of its points.
    pub(crate) fn cells(&self) -> impl Iterator<Item = &[u32]> {
        self.start.windows(2).filter(|w| w[1] > w[0]).map(|w| &self.index[w[0] as usize..w[1] as usize])
    }
}

/// The axis-aligned bounds of a cloud; `None` when empty or not finite.
pub(crate) fn bounds(points: &[Point3<f64>]) -> Option<(Point3<f64>, Point3<f64>)> {
    let first = points.first()?;
    let mut lo = *first;
    let mut hi = *first;
    for p in points {
        if !p.coords.iter().all(|x| x.is_finite()) {
            return None;
        }
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    Some((lo, hi))
}

/// A cell side for nearest-neighbour search: about the mean spacing the
/// cloud would have if it filled its bounding box, so that a cell holds a few
/// points of a surface and the first ring or two of cells finds the nearest.
pub(crate) fn auto_cell(points: &[Point3<f64>]) -> f64 {
    let Some((lo, hi)) = bounds(points) else { return 1e-3 };
    let e = hi - lo;
    let longest = e.max().max(1e-6);
    // Flat or linear clouds: measure only the extents that are not degenerate.
    let floor = longest * 1e-3;
    let vol = e.x.max(floor) * e.y.max(floor) * e.z.max(floor);
    (vol / points.len() as f64).cbrt().clamp(longest * 1e-4, longest)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(n: usize) -> Vec<Point3<f64>> {
        // A deterministic scatter (golden-ratio sequences) in a 30 x 20 x 5 mm box.
        (0..n)
            .map(|i| {
                let f = i as f64;
                Point3::new(
                    (f * 0.618_034).fract() * 0.03,
                    (f * 0.754_878).fract() * 0.02,
                    (f * 0.569_840).fract() * 0.005,
                )
            })
            .collect()
    }

    #[test]
    fn nearest_and_radius_match_brute_force() {
        let pts = cloud(3000);
        let grid = PointGrid::new(&pts, auto_cell(&pts)).unwrap();
        for q in cloud(200).iter().map(|p| p + Vector3::new(0.004, -0.003, 0.002)) {
            let brute = pts
                .iter()
                .enumerate()
                .map(|(i, p)| (i, (p - q).norm_squared()))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            let got = grid.nearest(&q, 1.0).unwrap();
            assert_eq!(got.1, brute.1);
            let within = pts.iter().filter(|p| (*p - q).norm() <= 0.002).count();
            let mut n = 0;
            grid.for_each_within(&q, 0.002, |_, _, _| n += 1);
            assert_eq!(n, within);
        }
        // Far outside the cloud, and a bound that excludes everything.
        let far = Point3::new(0.5, -0.2, 0.1);
        assert!(grid.nearest(&far, 1.0).is_some());
        assert!(grid.nearest(&far, 0.1).is_none());
        assert!(PointGrid::new(&[], 1e-3).is_none());
    }
}
