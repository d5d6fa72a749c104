//! Fill ratio of every fine cell: the volume fraction of the cell inside the body.
//!
//! Rays parallel to `z` are cast through a `k × k` grid of points in every fine column of
//! cells; along each ray the inside intervals are found exactly (sorted signed crossings,
//! winding number > 0) and their lengths are deposited in the cells they cross. The fill
//! is therefore exact along `z` and a midpoint rule of resolution `h / k` across; the
//! fill-weighted volume equals the mesh volume to well under 0.1 % with the default `k`.
//!
//! Point-in-triangle tests use a top-left tie rule with edge functions evaluated in a
//! canonical vertex order, so a ray through a shared edge or vertex is counted exactly
//! once: the parity stays right on watertight meshes.

use super::lattice::pack;
use super::mesh::TriMesh;
use rayon::prelude::*;

/// Default number of rays per fine cell along each of `x` and `y`:
/// at least 4, and at least 512 rays across the root cube.
pub fn default_samples(max_level: u32) -> u32 {
    (512u32 >> max_level.min(9)).max(4)
}

/// Rays whose winding number left `{0, 1}` (over a z interval longer than round-off): the
/// surface intersects itself or has overlapping shells. A closed, consistently oriented,
/// embedded surface has winding 0 outside and 1 inside everywhere.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WindingCheck {
    pub bad_rays: usize,
    /// Volume sampled by those rays where the winding is not 0 or 1 (m³): the doubly
    /// enclosed (or negatively enclosed) volume, to the resolution of the rays.
    pub bad_volume: f64,
    /// A point on the first such ray, inside the doubly enclosed (or negative) interval.
    pub example: [f64; 3],
}

/// Returns `(cell key, fill)` for every fine cell with a positive fill, sorted by key.
/// `origin`/`size` describe the root cube; `n = 2^max_level` cells per axis.
#[cfg(test)]
pub fn mesh_fill(mesh: &TriMesh, origin: [f64; 3], size: f64, max_level: u32, samples: u32) -> Vec<(u64, f64)> {
    mesh_fill_checked(mesh, origin, size, max_level, samples).0
}

/// [`mesh_fill`] and the rays along which the winding number left `{0, 1}`.
pub fn mesh_fill_checked(mesh: &TriMesh, origin: [f64; 3], size: f64, max_level: u32, samples: u32) -> (Vec<(u64, f64)>, WindingCheck) {
    let n = 1usize << max_level;
    let h = size / n as f64;
    let k = samples.max(1) as usize;
    // Bucket triangles by the fine columns their xy bounding box overlaps.
    let col_of = |x: f64, o: f64| -> isize { ((x - o) / h).floor() as isize };
    let mut counts = vec![0u32; n * n + 1];
    let mut ranges = Vec::with_capacity(mesh.triangles.len());
    for t in &mesh.triangles {
        let p: Vec<[f64; 3]> = t.iter().map(|&i| mesh.vertices[i as usize]).collect();
        let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for q in &p {
            x0 = x0.min(q[0]);
            x1 = x1.max(q[0]);
            y0 = y0.min(q[1]);
            y1 = y1.max(q[1]);
        }
        let cx0 = col_of(x0, origin[0]).max(0);
        let cx1 = col_of(x1, origin[0]).min(n as isize - 1);
        let cy0 = col_of(y0, origin[1]).max(0);
        let cy1 = col_of(y1, origin[1]).min(n as isize - 1);
        ranges.push((cx0, cx1, cy0, cy1));
        if cx0 > cx1 || cy0 > cy1 {
            continue;
        }
        for cy in cy0..=cy1 {
            for cx in cx0..=cx1 {
                counts[cy as usize * n + cx as usize + 1] += 1;
            }
        }
    }
    for i in 0..n * n {
        counts[i + 1] += counts[i];
    }
    let mut fillpos = counts.clone();
    let mut bucket = vec![0u32; counts[n * n] as usize];
    for (ti, &(cx0, cx1, cy0, cy1)) in ranges.iter().enumerate() {
        if cx0 > cx1 || cy0 > cy1 {
            continue;
        }
        for cy in cy0..=cy1 {
            for cx in cx0..=cx1 {
                let c = cy as usize * n + cx as usize;
                bucket[fillpos[c] as usize] = ti as u32;
                fillpos[c] += 1;
            }
        }
    }
    let ray_weight = 1.0 / (h * (k * k) as f64);
    let oz = origin[2];
    let top = oz + size;
    let eps = 1e-9 * h;
    let ray_area = (h / k as f64) * (h / k as f64);
    let columns: Vec<(Vec<(u64, f64)>, WindingCheck)> = (0..n * n)
        .into_par_iter()
        .map(|c| {
            let tris = &bucket[counts[c] as usize..counts[c + 1] as usize];
            let mut check = WindingCheck::default();
            if tris.is_empty() {
                return (Vec::new(), check);
            }
            let (cx, cy) = (c % n, c / n);
            let mut depth = vec![0.0f64; n];
            let mut hits: Vec<(f64, i32)> = Vec::new();
            for sy in 0..k {
                for sx in 0..k {
                    let px = origin[0] + (cx as f64 + (sx as f64 + 0.5) / k as f64) * h;
                    let py = origin[1] + (cy as f64 + (sy as f64 + 0.5) / k as f64) * h;
                    hits.clear();
                    for &ti in tris {
                        if let Some(hit) = ray_hit(mesh, mesh.triangles[ti as usize], px, py) {
                            hits.push(hit);
                        }
                    }
                    if hits.is_empty() {
                        continue;
                    }
                    hits.sort_by(|a, b| a.0.total_cmp(&b.0));
                    let mut winding = 0;
                    let mut prev = oz;
                    let mut bad = false;
                    for &(z, d) in &hits {
                        if winding > 0 {
                            deposit(&mut depth, prev.max(oz), z.min(top), oz, h);
                        }
                        if !(0..=1).contains(&winding) && z - prev > eps {
                            check.bad_volume += (z - prev) * ray_area;
                            if !bad {
                                bad = true;
                                if check.bad_rays == 0 {
                                    check.example = [px, py, 0.5 * (prev + z)];
                                }
                                check.bad_rays += 1;
                            }
                        }
                        winding += d;
                        prev = z;
                    }
                    if winding > 0 {
                        deposit(&mut depth, prev.max(oz), top, oz, h);
                    }
                }
            }
            let cells = depth
                .iter()
                .enumerate()
                .filter(|(_, &d)| d > 0.0)
                .map(|(kz, &d)| (pack(cx as u32, cy as u32, kz as u32), (d * ray_weight).min(1.0)))
                .collect();
            (cells, check)
        })
        .collect();
    let mut check = WindingCheck::default();
    for (_, c) in &columns {
        if c.bad_rays > 0 && check.bad_rays == 0 {
            check.example = c.example;
        }
        check.bad_rays += c.bad_rays;
        check.bad_volume += c.bad_volume;
    }
    let mut out: Vec<(u64, f64)> = columns.into_iter().flat_map(|e| e.0).collect();
    out.sort_unstable_by_key(|e| e.0);
    (out, check)
}

/// Adds the length of `[z0, z1]` inside each cell of the column.
pub(super) fn deposit(depth: &mut [f64], z0: f64, z1: f64, oz: f64, h: f64) {
    if z1 <= z0 {
        return;
    }
    let n = depth.len();
    let k0 = (((z0 - oz) / h).floor() as isize).clamp(0, n as isize - 1) as usize;
    let k1 = (((z1 - oz) / h).floor() as isize).clamp(0, n as isize - 1) as usize;
    for (kz, d) in depth.iter_mut().enumerate().take(k1 + 1).skip(k0) {
        let lo = (oz + kz as f64 * h).max(z0);
        let hi = (oz + (kz + 1) as f64 * h).min(z1);
        if hi > lo {
            *d += hi - lo;
        }
    }
}

/// Edge function of the directed edge `a → b` at `p`, evaluated in the canonical order
/// of the vertex indices so that the two triangles sharing an edge get exactly opposite
/// values.
#[inline]
fn edge_fn(ia: u32, a: [f64; 3], ib: u32, b: [f64; 3], px: f64, py: f64) -> f64 {
    let f = |u: [f64; 3], v: [f64; 3]| (v[0] - u[0]) * (py - u[1]) - (v[1] - u[1]) * (px - u[0]);
    if ia < ib { f(a, b) } else { -f(b, a) }
}

/// Top-left rule: for a point exactly on an edge, only one of the two directions owns it.
#[inline]
fn owns_edge(a: [f64; 3], b: [f64; 3]) -> bool {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    dy > 0.0 || (dy == 0.0 && dx < 0.0)
}

/// Crossing of the vertical line through `(px, py)` with a triangle: `(z, winding change)`;
/// entering the body (outward normal pointing down) is `+1`.
#[inline]
pub(super) fn ray_hit(mesh: &TriMesh, t: [u32; 3], px: f64, py: f64) -> Option<(f64, i32)> {
    let mut idx = t;
    let mut p = [mesh.vertices[t[0] as usize], mesh.vertices[t[1] as usize], mesh.vertices[t[2] as usize]];
    let area = (p[1][0] - p[0][0]) * (p[2][1] - p[0][1]) - (p[1][1] - p[0][1]) * (p[2][0] - p[0][0]);
    if area == 0.0 {
        return None;
    }
    // Outward normal up (area > 0) means leaving the body when going up.
    let delta = if area > 0.0 { -1 } else { 1 };
    if area < 0.0 {
        idx.swap(1, 2);
        p.swap(1, 2);
    }
    let mut w = [0.0; 3];
    for e in 0..3 {
        let (i, j) = ((e + 1) % 3, (e + 2) % 3);
        let we = edge_fn(idx[i], p[i], idx[j], p[j], px, py);
        if we < 0.0 || (we == 0.0 && !owns_edge(p[i], p[j])) {
            return None;
        }
        w[e] = we;
    }
    let s = w[0] + w[1] + w[2];
    if s <= 0.0 {
        return None;
    }
    let z = (w[0] * p[0][2] + w[1] * p[1][2] + w[2] * p[2][2]) / s;
    Some((z, delta))
}

/// Exact fill of the cells of an axis-aligned box `[lo, hi]`: products of 1-D overlaps.
pub fn box_fill(lo: [f64; 3], hi: [f64; 3], origin: [f64; 3], size: f64, max_level: u32) -> Vec<(u64, f64)> {
    let n = 1usize << max_level;
    let h = size / n as f64;
    let mut per_axis: Vec<Vec<(u32, f64)>> = Vec::new();
    for c in 0..3 {
        let mut v = Vec::new();
        let i0 = (((lo[c] - origin[c]) / h).floor() as isize).clamp(0, n as isize - 1) as usize;
        let i1 = (((hi[c] - origin[c]) / h).ceil() as isize).clamp(0, n as isize) as usize;
        for i in i0..i1 {
            let a = (origin[c] + i as f64 * h).max(lo[c]);
            let b = (origin[c] + (i + 1) as f64 * h).min(hi[c]);
            let f = ((b - a) / h).clamp(0.0, 1.0);
            if f > 1e-12 {
                v.push((i as u32, if f > 1.0 - 1e-12 { 1.0 } else { f }));
            }
        }
        per_axis.push(v);
    }
    let mut out = Vec::with_capacity(per_axis[0].len() * per_axis[1].len() * per_axis[2].len());
    for &(k, fz) in &per_axis[2] {
        for &(j, fy) in &per_axis[1] {
            for &(i, fx) in &per_axis[0] {
                out.push((pack(i, j, k), fx * fy * fz));
            }
        }
    }
    out.sort_unstable_by_key(|e| e.0);
    out
}
