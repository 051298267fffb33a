//! The vessel centerline (seed 000 §II.D): a skeleton of the reconstructed
//! lumen by contraction (in the spirit of the Laplacian-based contraction of
//! the paper's ref. [37]), split into branches at its end points and
//! bifurcations (Algorithm 1 lines 1-6), and the branch that holds both the
//! insertion and the target point (lines 7-8).

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};

use super::spatial::PointGrid;

/// The contraction's density cloud has cells of `neighbourhood_m / 3`: fine
/// enough that the kernel-weighted means do not feel the cells (the
/// skeleton's median error is 0.01-0.05 mm), coarse enough that a ball query
/// visits a few hundred of them.
const DENSITY_CELLS_PER_NEIGHBOURHOOD: f64 = 3.0;

/// The local direction is the principal axis of the lumen within this many
/// neighbourhoods: at a tube's end a ball of the neighbourhood's size is about
/// as long as it is wide, one twice as large is clearly longer.
const DIRECTION_RADIUS_FACTOR: f64 = 2.0;

/// A point has converged once a step moves it less than this fraction of
/// the density cell.
const CONVERGED_FRACTION: f64 = 1e-2;

/// A lumen point weighs as its depth (distance to the lumen's boundary) to
/// this power, times the number of points it stands for.
const DEPTH_POWER: i32 = 4;

/// Contracts the lumen's interior points `inside` (e.g.
/// [`super::reconstruction::inside_points`], voxel centres) onto its medial
/// axis and returns that axis as points about `spacing_m` apart (§II.D, in
/// the spirit of the Laplacian-based contraction of ref. [37]).
///
/// Method: a subspace-constrained mean shift, the contraction's idea (move
/// every point toward the mean of its neighbours) in a form that converges:
/// 1. the lumen is summarised as a density cloud, the centroids of `inside`
///    in cells of `neighbourhood_m / 3`, each weighing the number of points
///    it stands for times its depth⁴ (depth: the distance to the nearest
///    boundary point, those with markedly fewer neighbours than the median
///    point). Weighing by depth makes the mean lean toward the medial axis
///    everywhere; with counts alone a neighbourhood that fits inside the
///    lumen sees a uniform cloud and does not move, and the neighbourhood
///    would have to exceed the lumen's radius;
/// 2. every centroid is a point to contract: for up to `iterations` steps it
///    moves toward the weighted mean of the density cloud within
///    `neighbourhood_m` (biweight kernel), minus the component of that move
///    along the local principal direction (the weighted PCA of the density
///    within `2 neighbourhood_m`): tubes contract transversally onto their
///    axis but not along it, so their ends do not retract. The neighbours are
///    always the original lumen's, not the contracted points': contracting
///    the contracted cloud (blurring) would keep pulling nearby branches
///    together and move a bifurcation distally with every iteration;
/// 3. the contracted points are thinned by greedy Poisson-disk sampling at
///    `spacing_m` (every point within `spacing_m` of a kept one), each kept
///    point replaced by the weighted centroid of the contracted points
///    nearest to it, which averages out their residual spread.
///
/// Branches closer than about `neighbourhood_m` still merge, so near a
/// narrow bifurcation the skeleton runs down the middle of the merged lumen;
/// [`centerline_graph`] moves the junction back to where the branches meet.
/// `neighbourhood_m` of 0.7-1.3 times the lumen's radius works (smaller is
/// slower); 20 iterations suffice. The depth assumes `inside` is a regular
/// lattice (voxel centres), where a boundary point lacks lattice neighbours.
/// Empty when `inside` is empty or not finite, or a parameter is not
/// positive.
pub fn skeleton(inside: &[Point3<f64>], neighbourhood_m: f64, iterations: usize, spacing_m: f64) -> Vec<Point3<f64>> {
    let h = neighbourhood_m;
    if inside.is_empty() || !(h > 0.0 && h.is_finite()) || !(spacing_m > 0.0 && spacing_m.is_finite()) {
        return vec![];
    }
    let cell = h / DENSITY_CELLS_PER_NEIGHBOURHOOD;
    let Some(cells) = PointGrid::new(inside, cell) else { return vec![] };
    let (density, weight): (Vec<Point3<f64>>, Vec<f64>) = cells
        .cells()
        .map(|members| {
            let sum = members.iter().fold(Vector3::zeros(), |s, &i| s + inside[i as usize].coords);
            (Point3::from(sum / members.len() as f64), members.len() as f64)
        })
        .unzip();
    let Some(grid) = PointGrid::new(&density, h) else { return vec![] };
    let boundary = boundary_points(inside);
    let weight: Vec<f64> = match PointGrid::new(&boundary, cell) {
        Some(bg) => density
            .iter()
            .zip(&weight)
            .map(|(p, w)| w * bg.nearest(p, f64::INFINITY).map_or(0.0, |(_, d2)| d2.sqrt()).powi(DEPTH_POWER))
            .collect(),
        None => weight,
    };
    let r_dir = DIRECTION_RADIUS_FACTOR * h;
    let still = CONVERGED_FRACTION * cells.cell_m();

    let contracted: Vec<Point3<f64>> = density
        .iter()
        .map(|start| {
            let mut p = *start;
            for _ in 0..iterations {
                let Some(step) = constrained_shift(&grid, &weight, &p, h, r_dir) else { break };
                p += step;
                if step.norm() < still {
                    break;
                }
            }
            p
        })
        .collect();
    thin(&contracted, &weight, spacing_m)
}

/// The points of `inside` on the lumen's boundary: those with markedly
/// fewer neighbours within 1.5 lattice steps (the median distance to the
/// nearest other point) than the median point has (18 inside a voxel lattice).
fn boundary_points(inside: &[Point3<f64>]) -> Vec<Point3<f64>> {
    let Some(coarse) = PointGrid::new(inside, super::spatial::auto_cell(inside)) else { return vec![] };
    let probe = coarse.cell_m() * 1.5;
    let every = (inside.len() / 2000).max(1);
    let mut nn: Vec<f64> = inside
        .iter()
        .step_by(every)
        .filter_map(|p| {
            let mut best = f64::INFINITY;
            coarse.for_each_within(p, probe, |_, _, d2| {
                if d2 > 1e-24 && d2 < best {
                    best = d2;
                }
            });
            best.is_finite().then(|| best.sqrt())
        })
        .collect();
    if nn.is_empty() {
        return inside.to_vec();
    }
    nn.sort_by(f64::total_cmp);
    let step = nn[nn.len() / 2];
    let Some(fine) = PointGrid::new(inside, 1.5 * step) else { return vec![] };
    let counts: Vec<usize> = inside
        .iter()
        .map(|p| {
            let mut n = 0;
            fine.for_each_within(p, 1.5 * step, |_, _, _| n += 1);
            n
        })
        .collect();
    let mut sorted = counts.clone();
    sorted.sort_unstable();
    let threshold = 0.8 * sorted[sorted.len() / 2] as f64;
    inside.iter().zip(&counts).filter(|(_, n)| (**n as f64) < threshold).map(|(p, _)| *p).collect()
}

/// One step of the subspace-constrained mean shift at `p`: the move to the
/// biweight mean within `h`, without its component along the principal
/// direction of the density within `r_dir`.
fn constrained_shift(grid: &PointGrid, weight: &[f64], p: &Point3<f64>, h: f64, r_dir: f64) -> Option<Vector3<f64>> {
    let (h2, r2) = (h * h, r_dir * r_dir);
    let (mut wm, mut sm) = (0.0, Vector3::zeros());
    let (mut wd, mut s1, mut s2) = (0.0, Vector3::zeros(), Matrix3::zeros());
    grid.for_each_within(p, r_dir, |i, q, d2| {
        let d = q - p;
        let kd = weight[i] * (1.0 - d2 / r2).powi(2);
        wd += kd;
        s1 += d * kd;
        s2 += d * d.transpose() * kd;
        if d2 < h2 {
            let km = weight[i] * (1.0 - d2 / h2).powi(2);
            wm += km;
            sm += d * km;
        }
    });
    if !(wm > 0.0 && wd > 0.0) {
        return None;
    }
    let shift = sm / wm;
    let mean = s1 / wd;
    let cov = s2 / wd - mean * mean.transpose();
    let eig = SymmetricEigen::try_new(cov, 1e-12, 0)?;
    let e1 = eig.eigenvectors.column(eig.eigenvalues.imax()).into_owned();
    Some(shift - e1 * e1.dot(&shift))
}

/// Greedy Poisson-disk thinning at `spacing_m`, each kept point replaced by
/// the weighted centroid of the points nearest to it.
fn thin(points: &[Point3<f64>], weight: &[f64], spacing_m: f64) -> Vec<Point3<f64>> {
    let Some(all) = PointGrid::new(points, spacing_m) else { return vec![] };
    let mut covered = vec![false; points.len()];
    let mut seeds = vec![];
    for (i, p) in points.iter().enumerate() {
        if covered[i] {
            continue;
        }
        seeds.push(*p);
        all.for_each_within(p, spacing_m, |j, _, _| covered[j] = true);
    }
    let Some(seed_grid) = PointGrid::new(&seeds, spacing_m) else { return vec![] };
    let mut sums = vec![(Vector3::zeros(), 0.0); seeds.len()];
    for (p, w) in points.iter().zip(weight) {
        if let Some((s, _)) = seed_grid.nearest(p, spacing_m * 1.0001) {
            sums[s].0 += p.coords * *w;
            sums[s].1 += *w;
        }
    }
    sums.iter().zip(&seeds).map(|((s, w), seed)| if *w > 0.0 { Point3::from(s / *w) } else { *seed }).collect()
}

/// The centerline as a tree: skeleton points joined by edges, with its end
/// points (degree 1) and bifurcations (degree 3 or more) (Algorithm 1 lines 1-6).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CenterlineGraph {
    pub points: Vec<Point3<f64>>,
    /// Undirected, `(a, b)` with `a < b`, indices into `points`.
    pub edges: Vec<(usize, usize)>,
    pub end_points: Vec<usize>,
    /// One point per bifurcation (adjacent candidates merged), placed where
    /// its arms meet.
    pub bifurcations: Vec<usize>,
}

/// Algorithm 1 lines 1-6: the skeleton's points joined into a tree.
///
/// Lines 1-2 classify a point by how many others lie within `eps_m` (1 end,
/// 2 central, 3+ bifurcation); lines 3-6 join points by walking from each end
/// point to the closest point until another end point is reached. Raw counts
/// and nearest-point walks both depend on the skeleton being an evenly spaced
/// single file of points, which a thinned skeleton is only approximately
/// (spacing varies between 1 and 2 `spacing_m`, and a bifurcation has a few
/// points side by side). So the same classification is made on a tree built
/// robustly instead:
/// 1. the minimum spanning tree of the graph joining points closer than
///    `eps_m` (Kruskal; 1.5-2.5 times the skeleton's spacing) — a tree by
///    construction, one per connected piece, and the shortest links are the
///    ones along the vessel;
/// 2. side twigs are pruned: a chain from a leaf to a branching point shorter
///    than `2 eps_m` is noise of the skeleton, not a branch (a real branch is
///    many spacings long); pruned points are dropped, isolated points too;
/// 3. a point's number of neighbours is its degree in the tree: 1 end point,
///    2 central, 3+ bifurcation candidate; candidates joined through the tree
///    by less than `2 eps_m` are one bifurcation, represented by the
///    candidate nearest their centroid;
/// 4. each bifurcation is moved to where its arms' lines meet, undoing the
///    contraction's distal shift of narrow junctions (see `refine_junction`:
///    the arms are fitted over `[2, 6] eps_m` from the junction, so the
///    branches must be roughly straight over that length, which they are
///    with `eps_m` ≈ 2.5 mm on a carotid).
///
/// Empty when the skeleton is empty or `eps_m` is not positive.
pub fn centerline_graph(skeleton: &[Point3<f64>], eps_m: f64) -> CenterlineGraph {
    let finite: Vec<Point3<f64>> =
        skeleton.iter().filter(|p| p.coords.iter().all(|x| x.is_finite())).copied().collect();
    if finite.is_empty() || !(eps_m > 0.0 && eps_m.is_finite()) {
        return CenterlineGraph::default();
    }
    let Some(grid) = PointGrid::new(&finite, eps_m) else { return CenterlineGraph::default() };
    let mut candidates = vec![];
    for (i, p) in finite.iter().enumerate() {
        grid.for_each_within(p, eps_m, |j, _, d2| {
            if j > i {
                candidates.push((d2, i, j));
            }
        });
    }
    candidates.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let mut sets = UnionFind::new(finite.len());
    let mut adj = vec![vec![]; finite.len()];
    for &(_, i, j) in &candidates {
        if sets.union(i, j) {
            adj[i].push(j);
            adj[j].push(i);
        }
    }

    prune_twigs(&finite, &mut adj, 2.0 * eps_m);

    let mut points = finite;
    let mut locked = vec![false; points.len()];
    let groups = bifurcation_groups(&points, &adj, 2.0 * eps_m);
    let reps: Vec<usize> =
        groups.iter().map(|g| refine_junction(&mut points, &mut adj, g, eps_m, &mut locked)).collect();

    // Re-index the points that are still connected.
    let mut new_index = vec![usize::MAX; points.len()];
    let mut kept = vec![];
    for (i, p) in points.iter().enumerate() {
        if !adj[i].is_empty() {
            new_index[i] = kept.len();
            kept.push(*p);
        }
    }
    let mut edges = vec![];
    let mut degree = vec![0usize; kept.len()];
    for (i, ns) in adj.iter().enumerate() {
        for &j in ns {
            if i < j {
                let (a, b) = (new_index[i], new_index[j]);
                edges.push((a, b));
                degree[a] += 1;
                degree[b] += 1;
            }
        }
    }
    let end_points: Vec<usize> = (0..kept.len()).filter(|&i| degree[i] == 1).collect();
    let bifurcations: Vec<usize> =
        reps.iter().filter_map(|&r| new_index.get(r).copied()).filter(|&r| r != usize::MAX && degree[r] >= 3).collect();
    CenterlineGraph { points: kept, edges, end_points, bifurcations }
}

/// Junction refinement: arms are fitted from this many `eps_m` from the
/// junction...
const ARM_FIT_FROM_EPS: f64 = 2.0;
/// ... to this many.
const ARM_FIT_TO_EPS: f64 = 6.0;
/// The arms' lines must pin the junction down in every direction: the
/// smallest eigenvalue of `Σ (I − u uᵀ)` (0 for parallel lines; 0.18 for a
/// Y with branches at +20° and −15° of the trunk).
const MIN_JUNCTION_CONDITION: f64 = 0.02;

/// Step 4 of [`centerline_graph`]: moves a bifurcation to where its arms
/// meet. Returns the index of the point that represents it.
///
/// A contraction merges two branches wherever their axes are closer than
/// about its neighbourhood, so the skeleton's junction lies distal of the
/// true one, by about `r / tan(θ/2)` for branches `θ` apart (6 mm for a
/// 35° carotid bifurcation of 3.5 mm radius), and joins the branches by a
/// short common stem. Farther out the skeleton is on the axes again: each
/// arm is fitted with a line over `[2, 6] eps_m` of path from the junction,
/// the junction is moved to the least-squares meeting point of those lines,
/// and each arm is cut at its point (beyond `2 eps_m`) nearest the new
/// junction and joined to it by a straight edge. Left as it was when fewer
/// than two arms are long enough, the lines are nearly parallel, or they do
/// not meet within `eps_m` of the point found.
fn refine_junction(
    points: &mut [Point3<f64>],
    adj: &mut [Vec<usize>],
    members: &[usize],
    eps_m: f64,
    locked: &mut [bool],
) -> usize {
    let centroid = members.iter().fold(Vector3::zeros(), |s, &m| s + points[m].coords) / members.len().max(1) as f64;
    let Some(rep) = members
        .iter()
        .copied()
        .min_by(|&a, &b| (points[a].coords - centroid).norm().total_cmp(&(points[b].coords - centroid).norm()))
    else {
        return usize::MAX;
    };
    // The junction's core: the members and the tree paths between them.
    let mut parent = vec![usize::MAX; points.len()];
    parent[rep] = rep;
    let mut stack = vec![rep];
    while let Some(at) = stack.pop() {
        for &n in &adj[at] {
            if parent[n] == usize::MAX {
                parent[n] = at;
                stack.push(n);
            }
        }
    }
    let mut in_core = vec![false; points.len()];
    in_core[rep] = true;
    for &m in members {
        let mut at = m;
        while at != usize::MAX && !in_core[at] {
            in_core[at] = true;
            at = if parent[at] == at { usize::MAX } else { parent[at] };
        }
    }
    // The arms: chains leaving the core, (node, path length from the core).
    let (from, to) = (ARM_FIT_FROM_EPS * eps_m, ARM_FIT_TO_EPS * eps_m);
    let mut arms: Vec<Vec<(usize, f64)>> = vec![];
    for c in (0..points.len()).filter(|&c| in_core[c]) {
        for &n in adj[c].iter().filter(|&&n| !in_core[n]) {
            let (mut prev, mut at, mut d) = (c, n, (points[n] - points[c]).norm());
            let mut arm = vec![];
            loop {
                arm.push((at, d));
                if adj[at].len() != 2 || d > to || locked[at] {
                    break;
                }
                let next = if adj[at][0] == prev { adj[at][1] } else { adj[at][0] };
                d += (points[next] - points[at]).norm();
                prev = at;
                at = next;
            }
            arms.push(arm);
        }
    }
    // A line through each arm's window, and their meeting point.
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    let mut lines = vec![];
    for arm in &arms {
        let window: Vec<Point3<f64>> =
            arm.iter().filter(|(_, d)| *d >= from && *d <= to).map(|(i, _)| points[*i]).collect();
        if let Some((c, u)) = fit_line(&window).filter(|_| window.len() >= 3) {
            let m = Matrix3::identity() - u * u.transpose();
            a += m;
            b += m * c.coords;
            lines.push((c, u));
        }
    }
    if lines.len() < 2 || arms.len() < 3 {
        return rep;
    }
    let Some(eig) = SymmetricEigen::try_new(a, 1e-15, 0) else { return rep };
    let weakest = eig.eigenvalues.min();
    if weakest.is_nan() || weakest < MIN_JUNCTION_CONDITION {
        return rep;
    }
    let Some(inv) = a.try_inverse() else { return rep };
    let meet = Point3::from(inv * b);
    let off_line = |(c, u): &(Point3<f64>, Vector3<f64>)| {
        let d = meet - c;
        (d - u * u.dot(&d)).norm()
    };
    if (meet - points[rep]).norm() > to || lines.iter().any(|l| off_line(l) > eps_m) {
        return rep;
    }
    // Re-wire: the core and each arm up to its point nearest the junction go.
    let mut keep = vec![];
    let mut drop = vec![];
    for arm in &arms {
        let cut = arm
            .iter()
            .enumerate()
            .filter(|(_, (_, d))| *d >= from)
            .min_by(|(_, (i, _)), (_, (j, _))| (points[*i] - meet).norm().total_cmp(&(points[*j] - meet).norm()))
            .map_or(0, |(k, _)| k);
        // Never cut through a point another junction kept.
        let cut = arm[..cut].iter().position(|(i, _)| locked[*i]).unwrap_or(cut);
        drop.extend(arm[..cut].iter().map(|(i, _)| *i));
        keep.push(arm[cut].0);
    }
    drop.extend((0..points.len()).filter(|&c| in_core[c] && c != rep));
    for x in drop {
        for n in std::mem::take(&mut adj[x]) {
            adj[n].retain(|&y| y != x);
        }
    }
    for n in std::mem::take(&mut adj[rep]) {
        adj[n].retain(|&y| y != rep);
    }
    points[rep] = meet;
    locked[rep] = true;
    for k in keep {
        if k != rep && !adj[rep].contains(&k) {
            adj[rep].push(k);
            adj[k].push(rep);
            locked[k] = true;
        }
    }
    rep
}

/// The centroid and principal direction of `points`; `None` for fewer than two.
fn fit_line(points: &[Point3<f64>]) -> Option<(Point3<f64>, Vector3<f64>)> {
    if points.len() < 2 {
        return None;
    }
    let n = points.len() as f64;
    let c = points.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / n;
    let cov = points.iter().fold(Matrix3::zeros(), |m, p| m + (p.coords - c) * (p.coords - c).transpose()) / n;
    let eig = SymmetricEigen::try_new(cov, 1e-15, 0)?;
    let u = eig.eigenvectors.column(eig.eigenvalues.imax()).into_owned();
    Some((Point3::from(c), u))
}

/// Removes the chains from a leaf to a branching point (degree ≥ 3) shorter
/// than `min_len`, repeatedly, until none is left.
fn prune_twigs(points: &[Point3<f64>], adj: &mut [Vec<usize>], min_len: f64) {
    loop {
        let mut removed_any = false;
        for leaf in 0..points.len() {
            if adj[leaf].len() != 1 {
                continue;
            }
            // Walk to the first node that is not a chain link.
            let (mut prev, mut at, mut len) = (leaf, adj[leaf][0], 0.0);
            let mut chain = vec![leaf];
            len += (points[at] - points[prev]).norm();
            while adj[at].len() == 2 && len < min_len {
                let next = if adj[at][0] == prev { adj[at][1] } else { adj[at][0] };
                chain.push(at);
                len += (points[next] - points[at]).norm();
                prev = at;
                at = next;
            }
            if adj[at].len() >= 3 && len < min_len {
                for &c in &chain {
                    for n in std::mem::take(&mut adj[c]) {
                        adj[n].retain(|&x| x != c);
                    }
                }
                removed_any = true;
            }
        }
        if !removed_any {
            return;
        }
    }
}

/// Groups the points of degree ≥ 3 that are joined through the tree by
/// less than `reach_m`: each group is one bifurcation.
fn bifurcation_groups(points: &[Point3<f64>], adj: &[Vec<usize>], reach_m: f64) -> Vec<Vec<usize>> {
    let is_candidate: Vec<bool> = adj.iter().map(|a| a.len() >= 3).collect();
    let mut grouped = vec![false; points.len()];
    let mut out = vec![];
    for start in 0..points.len() {
        if !is_candidate[start] || grouped[start] {
            continue;
        }
        let mut members = vec![];
        // Grow the group: from every member, search the tree within reach.
        let mut queue = vec![start];
        grouped[start] = true;
        while let Some(m) = queue.pop() {
            members.push(m);
            let mut stack = vec![(m, usize::MAX, 0.0)];
            while let Some((at, from, d)) = stack.pop() {
                for &n in &adj[at] {
                    if n == from {
                        continue;
                    }
                    let dn = d + (points[n] - points[at]).norm();
                    if dn >= reach_m {
                        continue;
                    }
                    if is_candidate[n] && !grouped[n] {
                        grouped[n] = true;
                        queue.push(n);
                    }
                    stack.push((n, at, dn));
                }
            }
        }
        out.push(members);
    }
    out
}

/// Disjoint sets of point indices (union by smaller root, path halving).
pub(crate) struct UnionFind(Vec<usize>);

impl UnionFind {
    pub(crate) fn new(n: usize) -> Self {
        UnionFind((0..n).collect())
    }

    pub(crate) fn find(&mut self, mut i: usize) -> usize {
        while self.0[i] != i {
            self.0[i] = self.0[self.0[i]];
            i = self.0[i];
        }
        i
    }

    /// Joins the sets of `a` and `b`; false when they were one already.
    pub(crate) fn union(&mut self, a: usize, b: usize) -> bool {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra == rb {
            return false;
        }
        self.0[ra.max(rb)] = ra.min(rb);
        true
    }
}

/// Every path through the tree from one end point to another (Algorithm 1
/// lines 3-6: "go on until another end point is reached"), as the points
/// along it, from the lower-indexed end point. n end points in one tree give
/// n (n - 1) / 2 paths; end points in different pieces are not joined.
pub fn branch_paths(g: &CenterlineGraph) -> Vec<Vec<Point3<f64>>> {
    let n = g.points.len();
    let mut adj = vec![vec![]; n];
    for &(a, b) in &g.edges {
        if a < n && b < n {
            adj[a].push(b);
            adj[b].push(a);
        }
    }
    let mut out = vec![];
    for (k, &from) in g.end_points.iter().enumerate() {
        if from >= n {
            continue;
        }
        // Parents of a search from `from`; the tree makes each path unique.
        let mut parent = vec![usize::MAX; n];
        parent[from] = from;
        let mut stack = vec![from];
        while let Some(at) = stack.pop() {
            for &m in &adj[at] {
                if parent[m] == usize::MAX {
                    parent[m] = at;
                    stack.push(m);
                }
            }
        }
        for &to in &g.end_points[k + 1..] {
            if to >= n || parent[to] == usize::MAX {
                continue;
            }
            let mut path = vec![g.points[to]];
            let mut at = to;
            while at != from {
                at = parent[at];
                path.push(g.points[at]);
            }
            path.reverse();
            out.push(path);
        }
    }
    out
}

/// The distance from `p` to the polyline through `path` (its nearest point
/// on any segment); infinite for an empty path.
pub fn polyline_distance(path: &[Point3<f64>], p: &Point3<f64>) -> f64 {
    match path {
        [] => f64::INFINITY,
        [q] => (p - q).norm(),
        _ => path
            .windows(2)
            .map(|w| {
                let ab = w[1] - w[0];
                let l2 = ab.norm_squared();
                let t = if l2 > 0.0 { ((p - w[0]).dot(&ab) / l2).clamp(0.0, 1.0) } else { 0.0 };
                (p - (w[0] + ab * t)).norm()
            })
            .fold(f64::INFINITY, f64::min),
    }
}

/// Algorithm 1 lines 7-8: the path with the least `d_i + d_t`, the distances
/// of the insertion and the target point from its polyline. `None` when there
/// is no path (or no finite distance).
pub fn select_branch(paths: &[Vec<Point3<f64>>], p_insert: &Point3<f64>, p_target: &Point3<f64>) -> Option<usize> {
    paths
        .iter()
        .enumerate()
        .map(|(i, path)| (i, polyline_distance(path, p_insert) + polyline_distance(path, p_target)))
        .filter(|(_, d)| d.is_finite())
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _)| i)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planning::reconstruction::inside_points;
    use crate::planning::synthetic::{Rng, YShape};
    use std::time::Instant;

    fn median(mut x: Vec<f64>) -> f64 {
        x.sort_by(f64::total_cmp);
        x[x.len() / 2]
    }

    #[test]
    fn skeleton_and_graph_of_a_y_volume() {
        for (a, b) in [(20.0f64, -15.0f64), (35.0, -35.0)] {
            let y = YShape::with_angles(a.to_radians(), b.to_radians());
            let v = y.volume(3e-4);
            let inside = inside_points(&v, 0.5);
            let t = Instant::now();
            let s = skeleton(&inside, 3.5e-3, 20, 1e-3);
            let elapsed = t.elapsed().as_secs_f64();
            let errors: Vec<f64> = s.iter().map(|p| y.axis_distance(p)).collect();
            let med = median(errors.clone());
            let worst = errors.iter().copied().fold(0.0, f64::max);
            let g = centerline_graph(&s, 2.5e-3);
            let bif =
                g.bifurcations.iter().map(|&i| (g.points[i] - y.bifurcation()).norm()).fold(f64::INFINITY, f64::min);
            let ends: Vec<f64> = y
                .ends()
                .iter()
                .map(|e| g.end_points.iter().map(|&i| (g.points[i] - e).norm()).fold(f64::INFINITY, f64::min))
                .collect();
            eprintln!(
                "Y {a}/{b} deg: {} inside -> {} skeleton points in {:.0} ms; axis error median {:.3} mm, max {:.3} mm; \
                 {} end points (nearest to the true ends {:.2?} mm), {} bifurcations ({:.2} mm off)",
                inside.len(),
                s.len(),
                elapsed * 1e3,
                med * 1e3,
                worst * 1e3,
                g.end_points.len(),
                ends.iter().map(|e| e * 1e3).collect::<Vec<_>>(),
                g.bifurcations.len(),
                bif * 1e3
            );
            assert!(med < 5e-4, "median {med}");
            assert_eq!(g.end_points.len(), 3);
            assert!(ends.iter().all(|e| *e < 1.5e-3), "{ends:?}");
            assert_eq!(g.bifurcations.len(), 1);
            assert!(bif < 1.5e-3, "bifurcation {bif}");
        }
    }

    /// The chain on a realistic sweep (150 images of 388 x 510 pixels of 0.1
    /// mm, every 0.4 mm along the trunk): reconstruction, skeleton, junction,
    /// and ICP of an independent, tilted sub-scan (2 mm, 3 degrees off) onto
    /// the model's surface. Slow to set up (rasterising 40 M pixels), so
    /// ignored; prints the times: `cargo test --release -- --ignored timing`.
    #[test]
    #[ignore]
    fn timing_pipeline() {
        use crate::planning::reconstruction::{MaskSlice, reconstruct, surface_points};
        use crate::planning::registration::icp;
        use nalgebra::{Isometry3, Rotation3, UnitQuaternion};
        let y = YShape::carotid();
        // Image columns along the Y's y, rows along its -z, normal along -x.
        let r = Rotation3::from_basis_unchecked(&[Vector3::y(), -Vector3::z(), -Vector3::x()]);
        let slices: Vec<MaskSlice> = (0..150)
            .map(|n| {
                let x = -0.036 + n as f64 * 4e-4;
                let pose = y.pose
                    * Isometry3::from_parts(
                        Vector3::new(x, -0.0194, 0.02).into(),
                        UnitQuaternion::from_rotation_matrix(&r),
                    );
                let mut mask = vec![0u8; 388 * 510];
                for v in 0..510 {
                    for u in 0..388 {
                        let p = pose * Point3::new((u as f64 + 0.5) * 1e-4, (v as f64 + 0.5) * 1e-4, 0.0);
                        mask[v * 388 + u] = u8::from(y.contains(&p));
                    }
                }
                MaskSlice::new(pose, 388, 510, [1e-4, 1e-4], mask.into()).unwrap()
            })
            .collect();
        let t = Instant::now();
        let v = reconstruct(&slices, 2.5e-4, 4e-4, 1e-3).unwrap();
        let t_rec = t.elapsed().as_secs_f64();
        let inside = inside_points(&v, 0.5);
        let t = Instant::now();
        let s = skeleton(&inside, 3.5e-3, 20, 1e-3);
        let t_skel = t.elapsed().as_secs_f64();
        let g = centerline_graph(&s, 2.5e-3);
        let bif = g.bifurcations.iter().map(|&i| (g.points[i] - y.bifurcation()).norm()).fold(f64::INFINITY, f64::min);
        let surface = surface_points(&v, 0.5);
        // The intra-operative sub-scan: 50 images every 0.5 mm around the
        // bifurcation, the probe tilted by 10 degrees, its own grid.
        let tilt = UnitQuaternion::from_euler_angles(0.0, 0.17, 0.05);
        let sub_slices: Vec<MaskSlice> = (0..50)
            .map(|n| {
                let x = -0.012 + n as f64 * 5e-4;
                let pose = y.pose
                    * Isometry3::from_parts(
                        Vector3::new(x, -0.0194, 0.02).into(),
                        tilt * UnitQuaternion::from_rotation_matrix(&r),
                    );
                let mut mask = vec![0u8; 388 * 510];
                for v in 0..510 {
                    for u in 0..388 {
                        let p = pose * Point3::new((u as f64 + 0.5) * 1e-4, (v as f64 + 0.5) * 1e-4, 0.0);
                        mask[v * 388 + u] = u8::from(y.contains(&p));
                    }
                }
                MaskSlice::new(pose, 388, 510, [1e-4, 1e-4], mask.into()).unwrap()
            })
            .collect();
        let sub = surface_points(&reconstruct(&sub_slices, 3e-4, 4e-4, 1e-3).unwrap(), 0.5);
        let b = y.bifurcation().coords;
        let moved = Isometry3::translation(b.x + 0.002, b.y - 0.001, b.z)
            * Isometry3::new(Vector3::zeros(), Vector3::new(0.02, -0.04, 0.03))
            * Isometry3::translation(-b.x, -b.y, -b.z);
        let src: Vec<Point3<f64>> = sub.iter().map(|p| moved * p).collect();
        let t = Instant::now();
        let reg = icp(&src, &surface, Isometry3::identity(), 100, 0.005).unwrap();
        let t_icp = t.elapsed().as_secs_f64();
        let worst = src.iter().map(|p| (reg.t_target_source * p - moved.inverse() * p).norm()).fold(0.0, f64::max);
        eprintln!("icp worst point error {:.4} mm, inliers {:.3}", worst * 1e3, reg.inlier_fraction);
        assert!(bif < 1.5e-3 && worst < 1e-4, "{bif} {worst}");
        eprintln!(
            "reconstruct {:?} in {:.0} ms; skeleton of {} points in {:.0} ms: {} ends, {} bifurcations ({:.2} mm off); \
             icp {} onto {} points: {} iterations in {:.0} ms, rms {:.3} mm",
            v.dims,
            t_rec * 1e3,
            inside.len(),
            t_skel * 1e3,
            g.end_points.len(),
            g.bifurcations.len(),
            bif * 1e3,
            src.len(),
            surface.len(),
            reg.iterations,
            t_icp * 1e3,
            reg.rms_m * 1e3
        );
    }

    #[test]
    fn graph_paths_and_branch_choice_on_a_y_centreline() {
        let y = YShape::carotid();
        // A noisy centreline, 1 mm apart, shuffled.
        let mut rng = Rng(3);
        let mut pts: Vec<Point3<f64>> = y
            .centreline(1e-3)
            .iter()
            .map(|p| p + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 1e-4)
            .collect();
        for i in (1..pts.len()).rev() {
            pts.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
        }
        let g = centerline_graph(&pts, 2e-3);
        // The junction's refinement drops the points within 2 eps of it.
        assert!(g.points.len() > pts.len() - 15, "{} of {}", g.points.len(), pts.len());
        assert_eq!(g.edges.len(), g.points.len() - 1, "a tree");
        assert_eq!(g.end_points.len(), 3);
        assert_eq!(g.bifurcations.len(), 1);
        let bif = (g.points[g.bifurcations[0]] - y.bifurcation()).norm();
        eprintln!("noisy centreline: bifurcation {:.3} mm off", bif * 1e3);
        assert!(bif < 1e-3);
        let paths = branch_paths(&g);
        assert_eq!(paths.len(), 3);
        // Insertion on the trunk, target on branch 0 (ends()[1]).
        let [start, end0, end1] = y.ends();
        let p_insert = start + (y.bifurcation() - start) * 0.3;
        let p_target = y.bifurcation() + (end0 - y.bifurcation()) * 0.8;
        let k = select_branch(&paths, &p_insert, &p_target).unwrap();
        let path = &paths[k];
        let (first, last) = (path[0], path[path.len() - 1]);
        let near = |a: Point3<f64>, b: Point3<f64>| (a - b).norm() < 1e-3;
        assert!((near(first, start) && near(last, end0)) || (near(first, end0) && near(last, start)));
        assert!(polyline_distance(path, &p_insert) < 5e-4 && polyline_distance(path, &p_target) < 5e-4);
        // The other branch's end is not on it.
        assert!(polyline_distance(path, &end1) > 1e-2);
        assert!(select_branch(&[], &p_insert, &p_target).is_none());
        assert!(centerline_graph(&[], 1e-3).points.is_empty());
        assert!(skeleton(&[], 4e-3, 10, 1e-3).is_empty());
    }
}
