//! Meshes as they come: the generalized winding number fills open, non-manifold,
//! self-intersecting and multi-shell surfaces (Jacobson et al. 2013).
//!
//! ```text
//! w(p) = Σ_t Ω_t(p) / 4π,   inside ⇔ w(p) ≥ ½
//! ```
//!
//! `Ω_t` is the signed solid angle of triangle `t` seen from `p` (Van Oosterom & Strackee):
//! `tan(Ω/2) = a·(b×c) / (|a||b||c| + (a·b)|c| + (b·c)|a| + (c·a)|b|)` with `a, b, c` the
//! vertices relative to `p`. On a closed, consistently oriented surface `w` is the exact
//! inside count (0 or 1); with holes it varies smoothly across them, and overlapping or nested
//! shells give `w ≥ 2` (filled as their union).
//!
//! Evaluation is hierarchical (Barill et al. 2018): a bounding-volume tree over the triangles
//! stores, per node, the vector area `N = Σ A_t` (`A_t` = area × outward normal) and its
//! area-weighted centre `p̃`. A node of radius `r` seen from `q` at distance `d = |p̃ − q| > β r`
//! contributes its dipole far field `Ω ≈ N·(p̃ − q)/d³`; nearer nodes are opened, leaves summed
//! exactly. (The first-order Taylor correction made curved patches at `d ≈ 2-3 r` worse, not
//! better, so the tree uses the dipole term with a wider opening criterion.)
//!
//! The fill uses the ray layout of the exact mesh fill: along each vertical ray the crossings
//! split `z` into intervals where `w` is smooth; `w` is evaluated at each interval's midpoint.
//! Where neighbouring midpoints disagree with the crossings between them (a hole, a flipped
//! patch) or a midpoint is far from an integer, the interval's ends are sampled too and the
//! `w = ½` crossing is found by bisection. On a clean closed mesh this reproduces the exact
//! fill's intervals. The rays of one fine column that cross the surface in the same sequence
//! of directions take the first such ray's verdict on their clean intervals: a hole changes
//! the sequence of the rays through it, which are then evaluated themselves.

use super::fill::{default_samples, deposit, ray_hit};
use super::lattice::pack;
use super::mesh::{MeshError, MeshReport, TriMesh};
use rayon::prelude::*;
use std::collections::HashMap;

#[cfg(test)]
mod tests;

/// Opening criterion: a node is used as a whole when `d > BETA r`. The dipole term's
/// relative error is about `(r/d)²`; at 3 the winding number is within about 0.02 of the
/// direct sum inside and outside a sphere with holes (0.05 at 2), far finer than the ½
/// threshold needs.
const BETA: f64 = 3.0;
/// Triangles per leaf of the tree.
const LEAF: usize = 8;

/// What the winding-number path found in the mesh and in its fill.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WindingReport {
    /// Vertices merged because they had exactly the same coordinates.
    pub welded_vertices: usize,
    /// Triangles dropped because they repeated a vertex.
    pub dropped_degenerate: usize,
    /// Vertices no triangle uses.
    pub unreferenced_vertices: usize,
    /// Edges used by one triangle only.
    pub boundary_edges: usize,
    /// Closed loops of boundary edges (holes).
    pub holes: usize,
    /// Edges shared by more than two triangles.
    pub non_manifold_edges: usize,
    /// Edges traversed twice in the same direction, before the orientation repair.
    pub inconsistent_edges: usize,
    /// Triangles turned to agree with their neighbours (the smaller part of each component).
    pub reoriented_triangles: usize,
    /// All triangles were turned because the enclosed volume was negative.
    pub flipped: bool,
    /// Connected pieces of the surface (shells).
    pub components: usize,
    /// Signed volume by the divergence theorem after the repairs (m³); exact for closed
    /// meshes, approximate for open ones.
    pub divergence_volume: f64,
    /// Surface area (m²).
    pub area: f64,
    /// Volume the fill found inside (`w ≥ ½`) at the finest level (m³).
    pub fill_volume: f64,
    /// Volume enclosed twice or more (`w ≥ 3/2`: overlapping or nested shells) (m³).
    pub overlap_volume: f64,
    /// Volume with negative winding (`w ≤ −½`: inside-out parts), left empty (m³).
    pub negative_volume: f64,
    /// Rays along which `w` crossed ½ between crossings (through holes or flipped patches).
    pub hole_rays: usize,
}

impl WindingReport {
    /// No boundary and no non-manifold edge: the divergence volume is the enclosed one.
    pub fn closed(&self) -> bool {
        self.boundary_edges == 0 && self.non_manifold_edges == 0
    }

    /// The same facts in the form every body reports.
    pub fn mesh_report(&self, enclosed_volume: f64) -> MeshReport {
        MeshReport {
            welded_vertices: self.welded_vertices,
            dropped_degenerate: self.dropped_degenerate,
            unreferenced_vertices: self.unreferenced_vertices,
            flipped: self.flipped,
            enclosed_volume,
            area: self.area,
        }
    }
}

fn find(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        parent[x as usize] = parent[parent[x as usize] as usize];
        x = parent[x as usize];
    }
    x
}

fn union(parent: &mut [u32], a: u32, b: u32) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra != rb {
        parent[ra.max(rb) as usize] = ra.min(rb);
    }
}

/// Accepts any triangle soup: validates what would make the fill meaningless (no triangles,
/// non-finite or out-of-range values, an absurd scale), welds exactly coincident vertices,
/// drops triangles that repeat a vertex, makes the orientation consistent within each
/// component and outward overall, and reports the topology it found.
pub fn soup(vertices: Vec<[f64; 3]>, triangles_in: &[[i64; 3]]) -> Result<(TriMesh, WindingReport), MeshError> {
    if vertices.is_empty() || triangles_in.is_empty() {
        return Err(MeshError::Empty { vertices: vertices.len(), triangles: triangles_in.len() });
    }
    for (i, v) in vertices.iter().enumerate() {
        if let Some(&x) = v.iter().find(|x| !x.is_finite()) {
            return Err(MeshError::NonFinite { vertex: i, value: x });
        }
    }
    let nv = vertices.len();
    let mut r = WindingReport::default();
    let welded = super::mesh::weld(&vertices, triangles_in)?;
    r.welded_vertices = welded.welded;
    r.dropped_degenerate = welded.dropped_degenerate;
    let mut tris = welded.triangles;
    if tris.is_empty() {
        return Err(MeshError::TooFew { vertices: nv, triangles: 0 });
    }
    // Undirected edge -> the triangles using it, with the direction each traverses it.
    let mut edges: HashMap<(u32, u32), Vec<(u32, bool)>> = HashMap::with_capacity(tris.len() * 3 / 2 + 1);
    for (t, tri) in tris.iter().enumerate() {
        for c in 0..3 {
            let (a, b) = (tri[c], tri[(c + 1) % 3]);
            edges.entry((a.min(b), a.max(b))).or_default().push((t as u32, a < b));
        }
    }
    let mut tparent: Vec<u32> = (0..tris.len() as u32).collect();
    let mut bparent: Vec<u32> = (0..nv as u32).collect();
    let mut boundary_vertices = Vec::new();
    let mut adj: Vec<Vec<(u32, bool)>> = vec![Vec::new(); tris.len()];
    for (&(a, b), uses) in &edges {
        for w in uses.windows(2) {
            union(&mut tparent, w[0].0, w[1].0);
        }
        match uses.len() {
            1 => {
                r.boundary_edges += 1;
                union(&mut bparent, a, b);
                boundary_vertices.push(a);
            }
            2 => {
                // `same`: both traverse the edge in the same direction (one must turn).
                let same = uses[0].1 == uses[1].1;
                r.inconsistent_edges += same as usize;
                adj[uses[0].0 as usize].push((uses[1].0, same));
                adj[uses[1].0 as usize].push((uses[0].0, same));
            }
            _ => r.non_manifold_edges += 1,
        }
    }
    let mut loops: Vec<u32> = boundary_vertices.iter().map(|&v| find(&mut bparent, v)).collect();
    loops.sort_unstable();
    loops.dedup();
    r.holes = loops.len();
    let mut roots: Vec<u32> = (0..tris.len() as u32).map(|t| find(&mut tparent, t)).collect();
    {
        let mut u = roots.clone();
        u.sort_unstable();
        u.dedup();
        r.components = u.len();
    }
    // Consistent orientation per component: walk across manifold edges, turning a neighbour
    // that traverses the shared edge in the same direction; keep the larger part as it was.
    if r.inconsistent_edges > 0 {
        let mut flip: Vec<Option<bool>> = vec![None; tris.len()];
        let mut members: Vec<u32> = Vec::new();
        for seed in 0..tris.len() {
            if flip[seed].is_some() {
                continue;
            }
            members.clear();
            flip[seed] = Some(false);
            let mut stack = vec![seed as u32];
            while let Some(t) = stack.pop() {
                members.push(t);
                let ft = flip[t as usize].unwrap();
                for &(u, same) in &adj[t as usize] {
                    if flip[u as usize].is_none() {
                        flip[u as usize] = Some(ft ^ same);
                        stack.push(u);
                    }
                }
            }
            let turned = members.iter().filter(|&&t| flip[t as usize] == Some(true)).count();
            let invert = 2 * turned > members.len();
            for &t in &members {
                let f = flip[t as usize].unwrap() ^ invert;
                flip[t as usize] = Some(f);
                if f {
                    tris[t as usize].swap(1, 2);
                    r.reoriented_triangles += 1;
                }
            }
        }
    }
    let mut used = vec![false; nv];
    for t in &tris {
        for &i in t {
            used[i as usize] = true;
        }
    }
    r.unreferenced_vertices = used.iter().filter(|u| !**u).count().saturating_sub(r.welded_vertices);
    roots.clear();
    let mut mesh = TriMesh { vertices, triangles: tris };
    let (lo, hi) = mesh.bounding_box();
    let extent = (0..3).map(|c| hi[c] - lo[c]).fold(0.0, f64::max);
    let maxabs = mesh.triangles.iter().flatten().flat_map(|&i| mesh.vertices[i as usize]).fold(0.0f64, |m, x| m.max(x.abs()));
    if !(1e-9..=1e9).contains(&extent) {
        return Err(MeshError::BadScale { extent });
    }
    if maxabs > 1e10 || maxabs > 1e8 * extent {
        return Err(MeshError::FarFromOrigin { distance: maxabs, extent });
    }
    let mut vol = mesh.signed_volume();
    if vol < 0.0 {
        for t in &mut mesh.triangles {
            t.swap(1, 2);
        }
        r.flipped = true;
        vol = -vol;
    }
    r.divergence_volume = vol;
    r.area = mesh.area();
    Ok((mesh, r))
}

#[derive(Debug, Clone, Copy)]
struct Node {
    /// Area-weighted centre `p̃`, radius `r` of the ball around it holding the node's triangles.
    centre: [f64; 3],
    radius: f64,
    /// Vector area `N = Σ A_t`.
    area: [f64; 3],
    /// Leaf: triangles `start..start + count`; inner: children `start`, `start + 1`... as indices.
    start: u32,
    count: u32,
    left: u32,
}

/// Hierarchy for fast winding-number queries (see the module docs).
#[derive(Debug, Clone)]
pub struct WindingTree {
    nodes: Vec<Node>,
    /// Triangle corners, in leaf order.
    tris: Vec<[[f64; 3]; 3]>,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

/// Signed solid angle of triangle `t` seen from `q` (Van Oosterom & Strackee).
#[inline]
fn solid_angle(t: &[[f64; 3]; 3], q: [f64; 3]) -> f64 {
    let (a, b, c) = (sub(t[0], q), sub(t[1], q), sub(t[2], q));
    let (la, lb, lc) = (norm(a), norm(b), norm(c));
    let det = dot(a, cross(b, c));
    let den = la * lb * lc + dot(a, b) * lc + dot(b, c) * la + dot(c, a) * lb;
    2.0 * det.atan2(den)
}

impl WindingTree {
    pub fn new(mesh: &TriMesh) -> Self {
        let mut tris: Vec<[[f64; 3]; 3]> = mesh.triangles.iter().map(|t| t.map(|i| mesh.vertices[i as usize])).collect();
        let n = tris.len();
        let mut nodes = Vec::with_capacity(2 * n / LEAF + 2);
        nodes.push(EMPTY_NODE);
        build(&mut nodes, &mut tris, 0, n, 0);
        Self { nodes, tris }
    }

    /// Generalized winding number `w(q)`.
    pub fn winding(&self, q: [f64; 3]) -> f64 {
        let mut sum = 0.0;
        let mut stack: [u32; 64] = [0; 64];
        let mut top = 1;
        while top > 0 {
            top -= 1;
            let nd = &self.nodes[stack[top] as usize];
            let d = sub(nd.centre, q);
            let d2 = dot(d, d);
            if d2 > (BETA * nd.radius).powi(2) {
                sum += dot(nd.area, d) / (d2 * d2.sqrt());
            } else if nd.left == u32::MAX {
                for t in &self.tris[nd.start as usize..(nd.start + nd.count) as usize] {
                    sum += solid_angle(t, q);
                }
            } else if top + 2 <= stack.len() {
                stack[top] = nd.left;
                stack[top + 1] = nd.left + 1;
                top += 2;
            } else {
                // Deeper than the stack (a degenerate tree): sum this subtree exactly.
                for t in &self.tris[nd.start as usize..(nd.start + nd.count) as usize] {
                    sum += solid_angle(t, q);
                }
            }
        }
        sum / (4.0 * std::f64::consts::PI)
    }

    /// `w(q)` by summing every triangle (the reference for tests).
    pub fn winding_exact(&self, q: [f64; 3]) -> f64 {
        self.tris.iter().map(|t| solid_angle(t, q)).sum::<f64>() / (4.0 * std::f64::consts::PI)
    }
}

const EMPTY_NODE: Node = Node { centre: [0.0; 3], radius: 0.0, area: [0.0; 3], start: 0, count: 0, left: u32::MAX };

/// Builds the subtree over `tris[start..end]` into `nodes[slot]`, splitting at the median
/// centroid along the longest axis; the two children of a node are stored next to each other.
fn build(nodes: &mut Vec<Node>, tris: &mut [[[f64; 3]; 3]], start: usize, end: usize, slot: usize) {
    let slice = &tris[start..end];
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let mut area = [0.0; 3];
    let mut weight = 0.0;
    let mut centre = [0.0; 3];
    for t in slice {
        for p in t {
            for c in 0..3 {
                lo[c] = lo[c].min(p[c]);
                hi[c] = hi[c].max(p[c]);
            }
        }
        let a = cross(sub(t[1], t[0]), sub(t[2], t[0])).map(|x| 0.5 * x);
        let w = norm(a);
        for c in 0..3 {
            area[c] += a[c];
            centre[c] += w * (t[0][c] + t[1][c] + t[2][c]) / 3.0;
        }
        weight += w;
    }
    let centre = if weight > 0.0 { centre.map(|x| x / weight) } else { std::array::from_fn(|c| 0.5 * (lo[c] + hi[c])) };
    let mut radius: f64 = 0.0;
    for t in slice {
        for p in t {
            radius = radius.max(norm(sub(*p, centre)));
        }
    }
    nodes[slot] = Node { centre, radius, area, start: start as u32, count: (end - start) as u32, left: u32::MAX };
    if end - start <= LEAF {
        return;
    }
    let axis = (0..3).max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b]))).unwrap();
    let mid = (start + end) / 2;
    let key = |t: &[[f64; 3]; 3]| t[0][axis] + t[1][axis] + t[2][axis];
    tris[start..end].select_nth_unstable_by(mid - start, |a, b| key(a).total_cmp(&key(b)));
    let left = nodes.len();
    nodes.push(EMPTY_NODE);
    nodes.push(EMPTY_NODE);
    nodes[slot].left = left as u32;
    build(nodes, tris, start, mid, left);
    build(nodes, tris, mid, end, left + 1);
}

/// What the winding fill measured, folded into [`WindingReport`].
#[derive(Debug, Clone, Copy, Default)]
pub struct WindingFillStats {
    pub overlap_volume: f64,
    pub negative_volume: f64,
    pub hole_rays: usize,
}

/// Fill ratio of every fine cell by the generalized winding number (see the module docs):
/// `(key, fill)` sorted by key for the cells with material.
pub fn winding_fill(mesh: &TriMesh, origin: [f64; 3], size: f64, max_level: u32, samples: Option<u32>) -> (Vec<(u64, f64)>, WindingFillStats) {
    let tree = WindingTree::new(mesh);
    let n = 1usize << max_level;
    let h = size / n as f64;
    // At most 16 x 16 rays per cell by default: each ray through a hole costs a few dozen
    // winding-number evaluations, and 16 already resolves a coarse cell's fill to about 0.1 %.
    let k = samples.unwrap_or_else(|| default_samples(max_level).min(16)).max(1) as usize;
    let (counts, bucket) = column_buckets(mesh, origin, h, n);
    let oz = origin[2];
    let top = oz + size;
    let ray_weight = 1.0 / (h * (k * k) as f64);
    let ray_area = (h / k as f64).powi(2);
    let eps = 1e-9 * h;
    let columns: Vec<(Vec<(u64, f64)>, WindingFillStats)> = (0..n * n)
        .into_par_iter()
        .map(|c| {
            let tris = &bucket[counts[c] as usize..counts[c + 1] as usize];
            let mut stats = WindingFillStats::default();
            if tris.is_empty() {
                return (Vec::new(), stats);
            }
            let (cx, cy) = (c % n, c / n);
            let mut depth = vec![0.0f64; n];
            let mut hits: Vec<(f64, i32)> = Vec::new();
            let mut bounds: Vec<f64> = Vec::new();
            // Rays of a column that cross the surface in the same sequence of directions share
            // the representative's verdict on each interval; only suspect intervals (and rays
            // with a new sequence, e.g. through a hole) are evaluated again.
            let mut seen: Vec<(Vec<i32>, Vec<(f64, bool)>)> = Vec::new();
            for sy in 0..k {
                for sx in 0..k {
                    let px = origin[0] + (cx as f64 + (sx as f64 + 0.5) / k as f64) * h;
                    let py = origin[1] + (cy as f64 + (sy as f64 + 0.5) / k as f64) * h;
                    hits.clear();
                    hits.extend(tris.iter().filter_map(|&ti| ray_hit(mesh, mesh.triangles[ti as usize], px, py)));
                    hits.sort_by(|a, b| a.0.total_cmp(&b.0));
                    bounds.clear();
                    bounds.push(oz);
                    bounds.extend(hits.iter().map(|h| h.0.clamp(oz, top)));
                    bounds.push(top);
                    let w = |z: f64| tree.winding([px, py, z]);
                    let sig: Vec<i32> = hits.iter().map(|h| h.1).collect();
                    let fresh = !seen.iter().any(|e| e.0 == sig);
                    if fresh {
                        seen.push((sig.clone(), classify(&bounds, &hits, eps, w)));
                    }
                    let verdict = &seen.iter().find(|e| e.0 == sig).expect("just added").1;
                    let mut crossed = false;
                    for j in 0..verdict.len() {
                        let (a, b) = (bounds[j], bounds[j + 1]);
                        if b - a <= eps {
                            continue;
                        }
                        let (wm, suspect) = verdict[j];
                        if !suspect && !wm.is_nan() {
                            if wm >= 0.5 {
                                deposit(&mut depth, a, b, oz, h);
                            }
                            if wm >= 1.5 {
                                stats.overlap_volume += (b - a) * ray_area;
                            } else if wm <= -0.5 {
                                stats.negative_volume += (b - a) * ray_area;
                            }
                            continue;
                        }
                        let wm = if fresh && !wm.is_nan() { wm } else { w(0.5 * (a + b)) };
                        crossed |= fill_suspect(&mut depth, a, b, wm, oz, h, w);
                    }
                    stats.hole_rays += crossed as usize;
                }
            }
            let cells = depth
                .iter()
                .enumerate()
                .filter(|(_, &d)| d > 0.0)
                .map(|(kz, &d)| (pack(cx as u32, cy as u32, kz as u32), (d * ray_weight).min(1.0)))
                .collect();
            (cells, stats)
        })
        .collect();
    let mut stats = WindingFillStats::default();
    for (_, s) in &columns {
        stats.overlap_volume += s.overlap_volume;
        stats.negative_volume += s.negative_volume;
        stats.hole_rays += s.hole_rays;
    }
    let mut out: Vec<(u64, f64)> = columns.into_iter().flat_map(|e| e.0).collect();
    out.sort_unstable_by_key(|e| e.0);
    (out, stats)
}

/// `w` at the midpoint of every interval between crossings (NaN for empty intervals) and
/// whether the interval is suspect: its midpoint is far from an integer, or the crossings
/// between it and the previous evaluated point (the ray's ends included) do not explain the
/// change of `w` (the smooth change across a hole).
fn classify(bounds: &[f64], hits: &[(f64, i32)], eps: f64, w: impl Fn(f64) -> f64) -> Vec<(f64, bool)> {
    let n = bounds.len() - 1;
    let mut out: Vec<(f64, bool)> = bounds.windows(2).map(|b| (if b[1] - b[0] > eps { w(0.5 * (b[0] + b[1])) } else { f64::NAN }, false)).collect();
    let mut prev: (Option<usize>, f64) = (None, w(bounds[0]));
    let mut jumps = 0i32;
    for j in 0..n {
        if j > 0 {
            jumps += hits[j - 1].1;
        }
        let wj = out[j].0;
        if wj.is_nan() {
            continue;
        }
        if (wj - wj.round()).abs() > 0.25 {
            out[j].1 = true;
        }
        if (wj - prev.1 - jumps as f64).abs() > 0.25 {
            out[j].1 = true;
            if let Some(pj) = prev.0 {
                out[pj].1 = true;
            }
        }
        prev = (Some(j), wj);
        jumps = 0;
    }
    if let Some(pj) = prev.0 {
        let jumps: i32 = hits[pj..].iter().map(|h| h.1).sum();
        if (w(bounds[n]) - prev.1 - jumps as f64).abs() > 0.25 {
            out[pj].1 = true;
        }
    }
    out
}

/// Fills the inside parts of a suspect interval `[a, b]` (midpoint value `wm`): `w` sampled
/// near both ends and at the middle, each change of side located by bisection to `1e-3 h`.
/// Returns whether `w` crossed ½ inside the interval.
fn fill_suspect(depth: &mut [f64], a: f64, b: f64, wm: f64, oz: f64, h: f64, w: impl Fn(f64) -> f64) -> bool {
    let d = (1e-3 * h).min(1e-3 * (b - a));
    let zs = [a + d, 0.5 * (a + b), b - d];
    let ws = [w(zs[0]), wm, w(zs[2])];
    let mut crossed = false;
    let mut start = if ws[0] >= 0.5 { Some(a) } else { None };
    for s in 0..2 {
        if (ws[s] >= 0.5) == (ws[s + 1] >= 0.5) {
            continue;
        }
        let (mut lo, mut hi) = (zs[s], zs[s + 1]);
        let inside_lo = ws[s] >= 0.5;
        while hi - lo > 1e-3 * h {
            let m = 0.5 * (lo + hi);
            if (w(m) >= 0.5) == inside_lo {
                lo = m;
            } else {
                hi = m;
            }
        }
        let zc = 0.5 * (lo + hi);
        crossed = true;
        match start.take() {
            Some(z0) => deposit(depth, z0, zc, oz, h),
            None => start = Some(zc),
        }
    }
    if let Some(z0) = start {
        deposit(depth, z0, b, oz, h);
    }
    crossed
}

/// Triangles by the fine columns their xy bounding box overlaps: CSR `(offsets, indices)`.
fn column_buckets(mesh: &TriMesh, origin: [f64; 3], h: f64, n: usize) -> (Vec<u32>, Vec<u32>) {
    let col = |x: f64, o: f64| ((x - o) / h).floor() as isize;
    let ranges: Vec<[isize; 4]> = mesh
        .triangles
        .iter()
        .map(|t| {
            let p = t.map(|i| mesh.vertices[i as usize]);
            let (x0, x1) = (p[0][0].min(p[1][0]).min(p[2][0]), p[0][0].max(p[1][0]).max(p[2][0]));
            let (y0, y1) = (p[0][1].min(p[1][1]).min(p[2][1]), p[0][1].max(p[1][1]).max(p[2][1]));
            [col(x0, origin[0]).max(0), col(x1, origin[0]).min(n as isize - 1), col(y0, origin[1]).max(0), col(y1, origin[1]).min(n as isize - 1)]
        })
        .collect();
    let mut counts = vec![0u32; n * n + 1];
    for r in &ranges {
        for cy in r[2]..=r[3] {
            for cx in r[0]..=r[1] {
                counts[cy as usize * n + cx as usize + 1] += 1;
            }
        }
    }
    for i in 0..n * n {
        counts[i + 1] += counts[i];
    }
    let mut pos = counts.clone();
    let mut bucket = vec![0u32; counts[n * n] as usize];
    for (ti, r) in ranges.iter().enumerate() {
        for cy in r[2]..=r[3] {
            for cx in r[0]..=r[1] {
                let c = cy as usize * n + cx as usize;
                bucket[pos[c] as usize] = ti as u32;
                pos[c] += 1;
            }
        }
    }
    (counts, bucket)
}
