//! Closed triangle meshes: validation and documented repairs.
//!
//! Repairs applied (reported in [`MeshReport`]): exactly coincident vertices are welded
//! (STL files store each triangle separately), triangles that repeat a vertex index are
//! dropped, and a mesh whose enclosed volume is negative (inward normals) is flipped.
//! Everything else that would give a wrong body is refused with a [`MeshError`].

use std::collections::HashMap;
use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum MeshError {
    #[error("the mesh is empty ({vertices} vertices, {triangles} triangles): pass a closed triangle surface")]
    Empty { vertices: usize, triangles: usize },
    #[error("the mesh has too few elements to bound a volume ({vertices} vertices, {triangles} non-degenerate triangles): a closed surface needs at least 4 of each (a tetrahedron); pass a closed triangle surface")]
    TooFew { vertices: usize, triangles: usize },
    #[error("vertex {vertex} has a non-finite coordinate ({value}): remove NaN/inf values from the vertex array")]
    NonFinite { vertex: usize, value: f64 },
    #[error("triangle {triangle} refers to vertex {index}, but there are only {vertices} vertices: indices are 0-based into the vertex array")]
    IndexOutOfRange { triangle: usize, index: i64, vertices: usize },
    #[error("the mesh is not closed: {boundary_edges} edges belong to a single triangle (e.g. edge between vertices {example:?}); close the holes (e.g. with a hole-filling tool) so the surface bounds a volume")]
    NotClosed { boundary_edges: usize, example: (u32, u32) },
    #[error("the mesh is not manifold: {edges} edges are shared by more than two triangles (e.g. edge {example:?}); split it into separate closed surfaces")]
    NonManifold { edges: usize, example: (u32, u32) },
    #[error("the triangle orientation is inconsistent: {edges} edges are traversed twice in the same direction (e.g. edge {example:?}); orient all triangles consistently (all normals outward)")]
    InconsistentOrientation { edges: usize, example: (u32, u32) },
    #[error("the mesh encloses no volume (|V| = {volume:e}): it is flat or degenerate; pass a closed surface around a solid")]
    ZeroVolume { volume: f64 },
    #[error("the mesh coordinates span {extent:e}, outside the supported range [1e-9, 1e9]: rescale the mesh (octoflex works in SI units, metres)")]
    BadScale { extent: f64 },
    #[error("the mesh lies {distance:e} from the origin, more than 1e10 (or over 1e8 times its own size {extent:e}), where float64 coordinates lose the precision of its cells: translate the mesh near the origin")]
    FarFromOrigin { distance: f64, extent: f64 },
    #[error("the surface intersects itself or has overlapping shells: {rays} sampling rays pass through a region enclosed twice or with negative winding ({:.3}% of the volume, more than the 0.1% filled as the union), e.g. near {point:?}; remove the self-intersections (e.g. with a mesh-repair or boolean-union tool, or merge overlapping parts into one closed surface)", 100.0 * .fraction)]
    SelfIntersecting { rays: usize, fraction: f64, point: [f64; 3] },
    #[error("the surface has {shells} closed shells, and the smaller ones ({inner_volume:e} m^3 together) lie inside the largest with the same orientation (normals outward), so their volume is enclosed twice ({:.3}% of the volume), e.g. near {point:?}; if an inner shell bounds a cavity, reverse its triangles' vertex order so its normals point into the cavity; if it is a separate part, remove it", 100.0 * .fraction)]
    NestedShells { shells: usize, inner_volume: f64, fraction: f64, point: [f64; 3] },
    #[error("regions from shells: the shell of triangle {triangle} is inside out (volume {volume:e} m^3, normals inward), a cavity, which is no region: build the body without regions=\"shells\" to keep it hollow, or reverse its triangles' vertex order if it is an inclusion")]
    InsideOutShell { triangle: usize, volume: f64 },
    #[error("regions from shells: the shells of triangles {a} and {b} intersect ({:.3}% of the smaller one's volume lies inside the other, neither 0 nor all of it), e.g. near {point:?}; each region needs a shell that lies wholly inside another or wholly outside it: separate them or merge them into one surface (e.g. with a mesh boolean tool)", 100.0 * .fraction)]
    ShellsIntersect { a: usize, b: usize, fraction: f64, point: [f64; 3] },
    #[error("regions from shells: the shell of triangle {triangle} (volume {volume:e} m^3) fills no fine cell at max_level {level}: it is thinner than the sampling rays; raise max_level or samples_per_cell, or remove it")]
    UnresolvedShell { triangle: usize, volume: f64, level: u32 },
}

/// What validation found and repaired.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MeshReport {
    /// Vertices merged because they had exactly the same coordinates.
    pub welded_vertices: usize,
    /// Triangles dropped because they repeated a vertex.
    pub dropped_degenerate: usize,
    /// Vertices no triangle uses (kept, but not part of the body).
    pub unreferenced_vertices: usize,
    /// The triangles were flipped because the enclosed volume was negative.
    pub flipped: bool,
    /// Enclosed volume by the divergence theorem, after repairs (m³).
    pub enclosed_volume: f64,
    /// Surface area (m²).
    pub area: f64,
}

/// A closed, consistently oriented triangle surface (outward normals).
#[derive(Debug, Clone)]
pub struct TriMesh {
    /// Vertex positions (m), as given (welding only changes triangle indices).
    pub vertices: Vec<[f64; 3]>,
    /// Triangles as 0-based vertex indices, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
}

/// Triangles over welded vertices (see [`weld`]).
pub(crate) struct Welded {
    pub triangles: Vec<[u32; 3]>,
    /// Vertices merged into an earlier one at the same position.
    pub welded: usize,
    /// Triangles dropped because two of their corners became one vertex.
    pub dropped_degenerate: usize,
}

/// Welds exactly coincident vertices (each maps to its first occurrence), checks the
/// indices and drops the triangles that repeat a vertex.
pub(crate) fn weld(vertices: &[[f64; 3]], triangles_in: &[[i64; 3]]) -> Result<Welded, MeshError> {
    let nv = vertices.len();
    let mut canon: Vec<u32> = (0..nv as u32).collect();
    let mut welded = 0;
    let mut seen: HashMap<[u64; 3], u32> = HashMap::with_capacity(nv);
    for (i, v) in vertices.iter().enumerate() {
        match seen.get(&v.map(norm_bits)) {
            Some(&j) => {
                canon[i] = j;
                welded += 1;
            }
            None => {
                seen.insert(v.map(norm_bits), i as u32);
            }
        }
    }
    drop(seen);
    let mut triangles = Vec::with_capacity(triangles_in.len());
    let mut dropped_degenerate = 0;
    for (t, tri) in triangles_in.iter().enumerate() {
        let mut out = [0u32; 3];
        for c in 0..3 {
            let idx = tri[c];
            if idx < 0 || idx as usize >= nv {
                return Err(MeshError::IndexOutOfRange { triangle: t, index: idx, vertices: nv });
            }
            out[c] = canon[idx as usize];
        }
        if out[0] == out[1] || out[1] == out[2] || out[0] == out[2] {
            dropped_degenerate += 1;
            continue;
        }
        triangles.push(out);
    }
    Ok(Welded { triangles, welded, dropped_degenerate })
}

impl TriMesh {
    /// Validates and repairs; see the module docs.
    pub fn new(vertices: Vec<[f64; 3]>, triangles_in: &[[i64; 3]]) -> Result<(Self, MeshReport), MeshError> {
        if vertices.is_empty() || triangles_in.is_empty() {
            return Err(MeshError::Empty { vertices: vertices.len(), triangles: triangles_in.len() });
        }
        if vertices.len() < 4 || triangles_in.len() < 4 {
            return Err(MeshError::TooFew { vertices: vertices.len(), triangles: triangles_in.len() });
        }
        for (i, v) in vertices.iter().enumerate() {
            for &x in v {
                if !x.is_finite() {
                    return Err(MeshError::NonFinite { vertex: i, value: x });
                }
            }
        }
        let nv = vertices.len();
        let mut report = MeshReport::default();
        let welded = weld(&vertices, triangles_in)?;
        report.welded_vertices = welded.welded;
        report.dropped_degenerate = welded.dropped_degenerate;
        let triangles = welded.triangles;
        if triangles.len() < 4 {
            return Err(MeshError::TooFew { vertices: nv, triangles: triangles.len() });
        }
        // Topology: every undirected edge must be used exactly once in each direction.
        let mut edges: HashMap<(u32, u32), (u32, u32)> = HashMap::with_capacity(triangles.len() * 3 / 2 + 1);
        for tri in &triangles {
            for c in 0..3 {
                let (a, b) = (tri[c], tri[(c + 1) % 3]);
                let e = edges.entry((a.min(b), a.max(b))).or_insert((0, 0));
                if a < b { e.0 += 1 } else { e.1 += 1 }
            }
        }
        let (mut open, mut nonman, mut incons) = (Vec::new(), Vec::new(), Vec::new());
        for (&k, &(f, r)) in &edges {
            match f + r {
                1 => open.push(k),
                2 if f != 1 => incons.push(k),
                2 => {}
                _ => nonman.push(k),
            }
        }
        if !open.is_empty() {
            open.sort();
            return Err(MeshError::NotClosed { boundary_edges: open.len(), example: open[0] });
        }
        if !nonman.is_empty() {
            nonman.sort();
            return Err(MeshError::NonManifold { edges: nonman.len(), example: nonman[0] });
        }
        if !incons.is_empty() {
            incons.sort();
            return Err(MeshError::InconsistentOrientation { edges: incons.len(), example: incons[0] });
        }
        let mut used = vec![false; nv];
        for tri in &triangles {
            for &i in tri {
                used[i as usize] = true;
            }
        }
        report.unreferenced_vertices = used.iter().filter(|u| !**u).count().saturating_sub(report.welded_vertices);
        let mut mesh = TriMesh { vertices, triangles };
        let (lo, hi) = mesh.bounding_box();
        let extent = (0..3).map(|c| hi[c] - lo[c]).fold(0.0, f64::max);
        let maxabs = mesh.vertices.iter().flat_map(|v| v.iter()).fold(0.0f64, |m, x| m.max(x.abs()));
        if !(1e-9..=1e9).contains(&extent) {
            return Err(MeshError::BadScale { extent });
        }
        if maxabs > 1e10 || maxabs > 1e8 * extent {
            return Err(MeshError::FarFromOrigin { distance: maxabs, extent });
        }
        let mut vol = mesh.signed_volume();
        if vol.abs() <= 1e-12 * extent.powi(3) {
            return Err(MeshError::ZeroVolume { volume: vol });
        }
        if vol < 0.0 {
            for t in &mut mesh.triangles {
                t.swap(1, 2);
            }
            report.flipped = true;
            vol = -vol;
        }
        report.enclosed_volume = vol;
        report.area = mesh.area();
        Ok((mesh, report))
    }

    /// Axis-aligned bounding box `(min, max)` of the referenced vertices.
    pub fn bounding_box(&self) -> ([f64; 3], [f64; 3]) {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for t in &self.triangles {
            for &i in t {
                let v = self.vertices[i as usize];
                for c in 0..3 {
                    lo[c] = lo[c].min(v[c]);
                    hi[c] = hi[c].max(v[c]);
                }
            }
        }
        (lo, hi)
    }

    /// Enclosed volume by the divergence theorem, `V = Σ a·(b×c) / 6`, relative to the
    /// bounding-box centre to limit round-off.
    pub fn signed_volume(&self) -> f64 {
        let (lo, hi) = self.bounding_box();
        let o = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, (lo[2] + hi[2]) / 2.0];
        let mut v = 0.0;
        for t in &self.triangles {
            let p = |i: u32| {
                let q = self.vertices[i as usize];
                [q[0] - o[0], q[1] - o[1], q[2] - o[2]]
            };
            let (a, b, c) = (p(t[0]), p(t[1]), p(t[2]));
            v += a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0]) + a[2] * (b[0] * c[1] - b[1] * c[0]);
        }
        v / 6.0
    }

    /// Signed volume of each closed shell (connected component of triangles sharing
    /// vertices), largest first.
    pub fn shell_volumes(&self) -> Vec<f64> {
        let (shell, count) = self.shells();
        let (lo, hi) = self.bounding_box();
        let o = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, (lo[2] + hi[2]) / 2.0];
        let mut out = vec![0.0; count];
        for (t, &s) in self.triangles.iter().zip(&shell) {
            let p = |i: u32| {
                let q = self.vertices[i as usize];
                [q[0] - o[0], q[1] - o[1], q[2] - o[2]]
            };
            let (a, b, c) = (p(t[0]), p(t[1]), p(t[2]));
            let v = a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0]) + a[2] * (b[0] * c[1] - b[1] * c[0]);
            out[s as usize] += v / 6.0;
        }
        out.sort_by(|a, b| b.total_cmp(a));
        out
    }

    /// The closed shells (connected components of triangles sharing vertices): the shell of
    /// every triangle, numbered in the order of their first triangles, and their count.
    pub fn shells(&self) -> (Vec<u32>, usize) {
        let mut parent: Vec<u32> = (0..self.vertices.len() as u32).collect();
        fn root(parent: &mut [u32], mut i: u32) -> u32 {
            while parent[i as usize] != i {
                parent[i as usize] = parent[parent[i as usize] as usize];
                i = parent[i as usize];
            }
            i
        }
        for t in &self.triangles {
            let r0 = root(&mut parent, t[0]);
            for &i in &t[1..] {
                let r = root(&mut parent, i);
                parent[r as usize] = r0;
            }
        }
        let mut number: HashMap<u32, u32> = HashMap::new();
        let shell = self
            .triangles
            .iter()
            .map(|t| {
                let n = number.len() as u32;
                *number.entry(root(&mut parent, t[0])).or_insert(n)
            })
            .collect();
        (shell, number.len())
    }

    /// The triangles of `pick`ed shells (`shell` as from [`shells`](Self::shells)) as a mesh of
    /// their own, the vertices renumbered in their order (so the fill's tie rules, which
    /// follow the vertex order, treat every triangle as in the whole mesh).
    pub fn submesh(&self, shell: &[u32], pick: impl Fn(u32) -> bool) -> TriMesh {
        let mut used = vec![false; self.vertices.len()];
        let tris: Vec<[u32; 3]> = self.triangles.iter().zip(shell).filter(|(_, &s)| pick(s)).map(|(t, _)| *t).collect();
        tris.iter().flatten().for_each(|&i| used[i as usize] = true);
        let mut new = vec![u32::MAX; self.vertices.len()];
        let mut vertices = Vec::new();
        for (i, _) in used.iter().enumerate().filter(|(_, &u)| u) {
            new[i] = vertices.len() as u32;
            vertices.push(self.vertices[i]);
        }
        TriMesh { vertices, triangles: tris.iter().map(|t| t.map(|i| new[i as usize])).collect() }
    }

    /// Total surface area.
    pub fn area(&self) -> f64 {
        let mut s = 0.0;
        for t in &self.triangles {
            let a = self.vertices[t[0] as usize];
            let b = self.vertices[t[1] as usize];
            let c = self.vertices[t[2] as usize];
            let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let w = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
            let n = [u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0]];
            s += 0.5 * (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        }
        s
    }
}

/// Bit pattern of a float with −0 folded into +0, for exact welding.
fn norm_bits(x: f64) -> u64 {
    if x == 0.0 { 0 } else { x.to_bits() }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub fn cube() -> (Vec<[f64; 3]>, Vec<[i64; 3]>) {
        let v: Vec<[f64; 3]> = (0..8).map(|a| [(a & 1) as f64, ((a >> 1) & 1) as f64, ((a >> 2) & 1) as f64]).collect();
        let f = vec![
            [0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
            [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5],
        ];
        (v, f)
    }

    #[test]
    fn cube_volume_and_flip() {
        let (v, f) = cube();
        let (m, r) = TriMesh::new(v.clone(), &f).unwrap();
        assert!((r.enclosed_volume - 1.0).abs() < 1e-14);
        assert!(!r.flipped);
        assert_eq!(m.triangles.len(), 12);
        let g: Vec<[i64; 3]> = f.iter().map(|t| [t[0], t[2], t[1]]).collect();
        let (_, r2) = TriMesh::new(v, &g).unwrap();
        assert!(r2.flipped);
        assert!((r2.enclosed_volume - 1.0).abs() < 1e-14);
    }

    #[test]
    fn open_and_inconsistent_meshes_are_refused() {
        let (v, mut f) = cube();
        f.pop();
        assert!(matches!(TriMesh::new(v.clone(), &f), Err(MeshError::NotClosed { .. })));
        let (v, mut f) = cube();
        f[0] = [0, 1, 2];
        assert!(matches!(TriMesh::new(v, &f), Err(MeshError::InconsistentOrientation { .. })));
        let (mut v, f) = cube();
        v[3][1] = f64::NAN;
        assert!(matches!(TriMesh::new(v, &f), Err(MeshError::NonFinite { vertex: 3, .. })));
    }

    #[test]
    fn too_few_scale_and_position_are_refused() {
        let (v, f) = cube();
        assert!(matches!(TriMesh::new(v[..3].to_vec(), &[[0, 1, 2]]), Err(MeshError::TooFew { vertices: 3, triangles: 1 })));
        assert!(matches!(TriMesh::new(vec![], &[]), Err(MeshError::Empty { .. })));
        let big: Vec<[f64; 3]> = v.iter().map(|p| p.map(|x| x * 1e12)).collect();
        assert!(matches!(TriMesh::new(big, &f), Err(MeshError::BadScale { .. })));
        let far: Vec<[f64; 3]> = v.iter().map(|p| p.map(|x| x + 1e12)).collect();
        assert!(matches!(TriMesh::new(far, &f), Err(MeshError::FarFromOrigin { .. })));
        let near: Vec<[f64; 3]> = v.iter().map(|p| p.map(|x| x + 1e3)).collect();
        assert!(TriMesh::new(near, &f).is_ok());
    }
}

/// A closed, outward-oriented UV sphere of radius `r` centred at `c`: `nu` segments around
/// the axis, `nv` bands from pole to pole (`nv ≥ 2`, `nu ≥ 3`). Vertices and triangle
/// indices in the form [`TriMesh::new`] takes. Used by tests and examples as a body with
/// partly filled cells everywhere on its surface.
pub fn uv_sphere(r: f64, nu: usize, nv: usize, c: [f64; 3]) -> (Vec<[f64; 3]>, Vec<[i64; 3]>) {
    let mut v = vec![[c[0], c[1], c[2] + r], [c[0], c[1], c[2] - r]];
    for i in 1..nv {
        let th = std::f64::consts::PI * i as f64 / nv as f64;
        for j in 0..nu {
            let ph = 2.0 * std::f64::consts::PI * j as f64 / nu as f64;
            v.push([c[0] + r * th.sin() * ph.cos(), c[1] + r * th.sin() * ph.sin(), c[2] + r * th.cos()]);
        }
    }
    let idx = |i: usize, j: usize| (2 + (i - 1) * nu + (j % nu)) as i64;
    let mut f = Vec::new();
    for j in 0..nu {
        f.push([0, idx(1, j), idx(1, j + 1)]);
        f.push([1, idx(nv - 1, j + 1), idx(nv - 1, j)]);
    }
    for i in 1..nv - 1 {
        for j in 0..nu {
            f.push([idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)]);
            f.push([idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)]);
        }
    }
    (v, f)
}
