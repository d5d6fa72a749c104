//! The signed distance to a closed triangle mesh: `φ(x) = ± |x − q(x)|` with `q(x)` the
//! closest surface point, found in a bounding-volume tree of the triangles (boxes split at
//! the median of their longest axis; a subtree is skipped when its box is farther than the
//! best distance so far), and the sign from the generalized winding number of the core
//! ([`WindingTree`]: inside where `w ≥ ½`). The normal is `(x − q)/|x − q|` pointing out
//! of the solid, the face normal where `x` lies on the surface.

use super::shape::{cross, dot, norm, scale, sub, Distance};
use crate::geometry::mesh::TriMesh;
use crate::geometry::winding::WindingTree;

const LEAF: usize = 4;

#[derive(Debug, Clone)]
struct Node {
    lo: [f64; 3],
    hi: [f64; 3],
    /// Leaf: triangles `start..end` of the permuted list; inner: `left`, `right` children.
    start: u32,
    end: u32,
    left: u32,
    right: u32,
}

/// A closed mesh obstacle: the mesh, its closest-point tree and its winding tree.
pub struct MeshSdf {
    mesh: TriMesh,
    nodes: Vec<Node>,
    order: Vec<u32>,
    winding: WindingTree,
    lo: [f64; 3],
    hi: [f64; 3],
}

impl std::fmt::Debug for MeshSdf {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "MeshSdf({} triangles)", self.mesh.triangles.len())
    }
}

/// Closest point of triangle `(a, b, c)` to `p` (Ericson, *Real-Time Collision Detection*, 5.1.5).
fn closest_on_triangle(p: [f64; 3], a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> [f64; 3] {
    let ab = sub(b, a);
    let ac = sub(c, a);
    let ap = sub(p, a);
    let d1 = dot(ab, ap);
    let d2 = dot(ac, ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = sub(p, b);
    let d3 = dot(ab, bp);
    let d4 = dot(ac, bp);
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return [a[0] + v * ab[0], a[1] + v * ab[1], a[2] + v * ab[2]];
    }
    let cp = sub(p, c);
    let d5 = dot(ab, cp);
    let d6 = dot(ac, cp);
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return [a[0] + w * ac[0], a[1] + w * ac[1], a[2] + w * ac[2]];
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        let bc = sub(c, b);
        return [b[0] + w * bc[0], b[1] + w * bc[1], b[2] + w * bc[2]];
    }
    let denom = 1.0 / (va + vb + vc);
    let v = vb * denom;
    let w = vc * denom;
    std::array::from_fn(|k| a[k] + ab[k] * v + ac[k] * w)
}

fn box_distance2(p: [f64; 3], lo: [f64; 3], hi: [f64; 3]) -> f64 {
    (0..3).map(|c| (lo[c] - p[c]).max(0.0).max(p[c] - hi[c]).powi(2)).sum()
}

impl MeshSdf {
    /// Builds the trees of a validated closed mesh (see [`TriMesh::new`]).
    pub fn new(mesh: TriMesh) -> Self {
        let winding = WindingTree::new(&mesh);
        let (lo, hi) = mesh.bounding_box();
        let mut order: Vec<u32> = (0..mesh.triangles.len() as u32).collect();
        let centroids: Vec<[f64; 3]> = mesh
            .triangles
            .iter()
            .map(|t| std::array::from_fn(|c| (mesh.vertices[t[0] as usize][c] + mesh.vertices[t[1] as usize][c] + mesh.vertices[t[2] as usize][c]) / 3.0))
            .collect();
        let mut nodes = Vec::new();
        Self::build(&mesh, &centroids, &mut order, 0, mesh.triangles.len(), &mut nodes);
        Self { mesh, nodes, order, winding, lo, hi }
    }

    fn build(mesh: &TriMesh, centroids: &[[f64; 3]], order: &mut [u32], start: usize, end: usize, nodes: &mut Vec<Node>) -> u32 {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for &t in &order[start..end] {
            for &v in &mesh.triangles[t as usize] {
                let p = mesh.vertices[v as usize];
                for c in 0..3 {
                    lo[c] = lo[c].min(p[c]);
                    hi[c] = hi[c].max(p[c]);
                }
            }
        }
        let id = nodes.len() as u32;
        nodes.push(Node { lo, hi, start: start as u32, end: end as u32, left: u32::MAX, right: u32::MAX });
        if end - start > LEAF {
            let axis = (0..3).max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b]))).unwrap_or(0);
            let mid = (start + end) / 2;
            order[start..end].select_nth_unstable_by(mid - start, |&a, &b| centroids[a as usize][axis].total_cmp(&centroids[b as usize][axis]));
            let l = Self::build(mesh, centroids, order, start, mid, nodes);
            let r = Self::build(mesh, centroids, order, mid, end, nodes);
            nodes[id as usize].left = l;
            nodes[id as usize].right = r;
        }
        id
    }

    pub fn mesh(&self) -> &TriMesh {
        &self.mesh
    }

    pub fn bounds(&self) -> ([f64; 3], [f64; 3]) {
        (self.lo, self.hi)
    }

    pub fn center(&self) -> [f64; 3] {
        std::array::from_fn(|c| 0.5 * (self.lo[c] + self.hi[c]))
    }

    fn tri(&self, t: u32) -> [[f64; 3]; 3] {
        let tr = self.mesh.triangles[t as usize];
        [self.mesh.vertices[tr[0] as usize], self.mesh.vertices[tr[1] as usize], self.mesh.vertices[tr[2] as usize]]
    }

    /// Closest surface point to `p` and its triangle.
    pub fn closest(&self, p: [f64; 3]) -> ([f64; 3], u32) {
        let mut best = (f64::INFINITY, p, 0u32);
        let mut stack = vec![0u32];
        while let Some(n) = stack.pop() {
            let node = &self.nodes[n as usize];
            if box_distance2(p, node.lo, node.hi) >= best.0 {
                continue;
            }
            if node.left == u32::MAX {
                for &t in &self.order[node.start as usize..node.end as usize] {
                    let [a, b, c] = self.tri(t);
                    let q = closest_on_triangle(p, a, b, c);
                    let d = sub(p, q);
                    let d2 = dot(d, d);
                    if d2 < best.0 {
                        best = (d2, q, t);
                    }
                }
            } else {
                // The nearer child last, so that it is searched first.
                let (l, r) = (node.left, node.right);
                let dl = box_distance2(p, self.nodes[l as usize].lo, self.nodes[l as usize].hi);
                let dr = box_distance2(p, self.nodes[r as usize].lo, self.nodes[r as usize].hi);
                if dl < dr {
                    stack.push(r);
                    stack.push(l);
                } else {
                    stack.push(l);
                    stack.push(r);
                }
            }
        }
        (best.1, best.2)
    }

    pub fn distance(&self, p: [f64; 3]) -> Distance {
        self.query(p).0
    }

    /// The signed distance at `p`, the closest surface point and its triangle.
    pub fn query(&self, p: [f64; 3]) -> (Distance, [f64; 3], u32) {
        let (q, t) = self.closest(p);
        let d = sub(p, q);
        let l = norm(d);
        let inside = self.winding.winding(p) >= 0.5;
        let [a, b, c] = self.tri(t);
        let face = cross(sub(b, a), sub(c, a));
        let face = scale(1.0 / norm(face).max(f64::MIN_POSITIVE), face);
        // Off the surface the gradient is along x − q; on it (or where round-off puts q
        // on the wrong side), the face normal.
        let normal = if l > 1e-12 * (1.0 + norm(p)) {
            let n = scale(if inside { -1.0 / l } else { 1.0 / l }, d);
            if dot(n, face) > -0.5 { n } else { face }
        } else {
            face
        };
        (Distance { phi: if inside { -l } else { l }, normal }, q, t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::mesh::uv_sphere;

    #[test]
    fn sphere_mesh_distance_matches_analytic() {
        let (v, t) = uv_sphere(0.5, 48, 24, [0.1, -0.2, 0.3]);
        let (mesh, _) = TriMesh::new(v, &t).unwrap();
        let sdf = MeshSdf::new(mesh);
        let mut rng = crate::test_scenes::xorshift(7);
        for _ in 0..200 {
            let p: [f64; 3] = std::array::from_fn(|_| 2.0 * rng() - 1.0);
            let exact = norm(sub(p, [0.1, -0.2, 0.3])) - 0.5;
            let d = sdf.distance(p);
            // The faceted sphere lies within r (1 − cos(π/24)) ≈ 4e-3 r inside the true one.
            assert!((d.phi - exact).abs() < 5e-3, "{p:?}: {} vs {exact}", d.phi);
            if exact.abs() > 0.02 {
                let g = sub(p, [0.1, -0.2, 0.3]);
                let g = scale(1.0 / norm(g), g);
                assert!(dot(g, d.normal) > 0.99, "normal {:?} vs {g:?}", d.normal);
            }
        }
    }
}
