//! [`SurfaceLevels::surface_for_camera`]: the camera-driven choice of each surface vertex's level.

use super::{cross, dot, norm, sub, Camera, CameraSurface, RenderError, RenderParams, RenderStats};
use crate::body::{Body, SurfaceLevels};
use std::time::Instant;

impl SurfaceLevels {
    /// The surface for a camera: hidden vertices at `hidden_level`, visible ones at the
    /// coarsest level whose error bound projects below `tolerance_px`.
    pub fn surface_for_camera(&self, body: &Body, u: &[f64], camera: &Camera, params: &RenderParams) -> Result<CameraSurface, RenderError> {
        let t0 = Instant::now();
        self.check_u(body, u)?;
        let frame = camera.frame()?;
        if !(params.tolerance_px > 0.0 && params.tolerance_px.is_finite()) {
            return Err(RenderError::Params(format!("tolerance_px must be finite and > 0, got {}", params.tolerance_px)));
        }
        if !(params.backface_cos.is_finite() && params.backface_cos >= 0.0 && params.backface_cos < 1.0) {
            return Err(RenderError::Params(format!("backface_cos must be in [0, 1), got {}", params.backface_cos)));
        }
        if !(params.frustum_margin_px.is_finite() && params.frustum_margin_px >= 0.0) {
            return Err(RenderError::Params(format!("frustum_margin_px must be finite and >= 0, got {}", params.frustum_margin_px)));
        }
        let nmax = self.nmax;
        let probe = params.probe_level.unwrap_or(nmax.saturating_sub(1));
        if probe > nmax {
            return Err(RenderError::Level { level: probe, max: nmax });
        }
        let hidden = params.hidden_level.min(nmax);
        let n = self.local_fine.len();
        let np1 = nmax as usize + 1;

        let (pyr, pyramid_values) = self.pyramid_for_surface(u);
        let (bounds, detail_values) = self.error_bounds(body, u, &pyr);
        let t1 = Instant::now();

        // 1. Probe surface; per vertex the frustum test (widened by the probe bound) and the
        //    level a visible vertex would need (from the depth lower bound).
        let pvals = self.values(&pyr, u, probe);
        let probe_pos: Vec<[f64; 3]> = (0..n).map(|i| self.position_at(body, pvals, i, probe)).collect();
        let mut in_frustum = vec![false; n];
        let mut need = vec![0u32; n];
        for i in 0..n {
            let b = &bounds[i * np1..(i + 1) * np1];
            let bc = b[probe as usize];
            let c = frame.to_camera(probe_pos[i]);
            in_frustum[i] = if c[2] + bc <= 0.0 {
                false // behind the eye even with the bound
            } else if c[2] - bc <= 0.0 {
                true // may reach the eye plane: keep it
            } else {
                let margin = params.frustum_margin_px + frame.pixel_bound(bc, c[2]);
                let px = frame.focal_px * c[0] / c[2];
                let py = frame.focal_px * c[1] / c[2];
                px.abs() <= frame.half_width_px + margin && py.abs() <= frame.half_height_px + margin
            };
            let z = c[2] - bc; // lower bound of the full-level depth
            need[i] = (0..=nmax).find(|&l| frame.pixel_bound(b[l as usize], z) <= params.tolerance_px).unwrap_or(nmax);
        }
        // 2. Facing, only where it matters (a vertex in the frustum needing more than
        //    `hidden_level`). s = n · (centroid − eye) > c |n| |r| means facing away
        //    (c = backface_cos). Every full-level vertex is within B (the probe bound) of its
        //    probe position, so |Δn| ≤ 2B(|e1| + |e2|) + 4B², |Δs| ≤ |Δn||r| + (|n| + |Δn|)B:
        //    a triangle is surely front- or back-facing when the margin decides; otherwise
        //    (near the silhouette, or small against B) its vertices are evaluated at Nmax and
        //    tested exactly. With the probe at Nmax every test is exact.
        let c = params.backface_cos;
        let mut facing = vec![false; n];
        let mut exact: Vec<Option<[f64; 3]>> = vec![None; n];
        let mut exact_evaluations = 0usize;
        let facing_away = |p: [[f64; 3]; 3], slack: Option<f64>| -> Option<bool> {
            let nrm = cross(sub(p[1], p[0]), sub(p[2], p[0]));
            let centroid = [(p[0][0] + p[1][0] + p[2][0]) / 3.0, (p[0][1] + p[1][1] + p[2][1]) / 3.0, (p[0][2] + p[1][2] + p[2][2]) / 3.0];
            let ray = sub(centroid, frame.eye);
            let (ln, lr) = (norm(nrm), norm(ray));
            let sv = dot(nrm, ray);
            match slack {
                None => Some(ln > 0.0 && lr > 0.0 && sv > c * ln * lr),
                Some(b) => {
                    let dn = 2.0 * b * (norm(sub(p[1], p[0])) + norm(sub(p[2], p[0]))) + 4.0 * b * b;
                    let ds = dn * lr + (ln + dn) * b;
                    if sv - ds > c * (ln + dn) * (lr + b) {
                        Some(true)
                    } else if sv + ds <= c * (ln - dn).max(0.0) * (lr - b).max(0.0) {
                        Some(false)
                    } else {
                        None
                    }
                }
            }
        };
        let matters = |i: usize| in_frustum[i] && need[i] > hidden;
        for t in &body.surface.triangles {
            let ids = [t[0] as usize, t[1] as usize, t[2] as usize];
            if !ids.iter().any(|&i| matters(i)) {
                continue;
            }
            let b = if probe == nmax { 0.0 } else { ids.iter().map(|&i| bounds[i * np1 + probe as usize]).fold(0.0, f64::max) };
            let decided = if probe == nmax { facing_away(ids.map(|i| probe_pos[i]), None) } else { facing_away(ids.map(|i| probe_pos[i]), Some(b)) };
            let away = match decided {
                Some(a) => a,
                None => {
                    let full = ids.map(|i| {
                        *exact[i].get_or_insert_with(|| {
                            exact_evaluations += 1;
                            self.position_at(body, u, i, nmax)
                        })
                    });
                    facing_away(full, None).unwrap_or(false)
                }
            };
            if !away {
                for &v in &ids {
                    facing[v] = true;
                }
            }
        }
        // A vertex is visible when in the frustum and, if it needs more than hidden_level,
        // on a camera-facing triangle (coarse-enough vertices need no facing test).
        let visible: Vec<bool> = (0..n).map(|i| in_frustum[i] && (need[i] <= hidden || facing[i])).collect();
        let t2 = Instant::now();

        // 3. Level choice and evaluation (positions already evaluated at Nmax are reused).
        let mut levels = vec![0u8; n];
        let mut bound = vec![0.0; n];
        for i in 0..n {
            let l = if visible[i] { need[i] } else { hidden };
            levels[i] = l as u8;
            bound[i] = bounds[i * np1 + l as usize];
        }
        let mut per_level = vec![0usize; np1];
        let mut marks: Vec<Vec<bool>> = body.hierarchy.levels.iter().map(|lv| vec![false; lv.keys.len()]).collect();
        let mut values_read = 0usize;
        let mut positions = Vec::with_capacity(n);
        let mut reused = 0usize;
        for i in 0..n {
            let l = levels[i] as u32;
            per_level[l as usize] += 1;
            for &v in &body.hierarchy.levels[l as usize].cell_corners[self.ancestors[l as usize][i] as usize] {
                let mk = &mut marks[l as usize][v as usize];
                if !*mk {
                    *mk = true;
                    values_read += 1;
                }
            }
            let reuse = if l == nmax { exact[i].or(if probe == nmax { Some(probe_pos[i]) } else { None }) } else if l == probe { Some(probe_pos[i]) } else { None };
            positions.push(match reuse {
                Some(p) => {
                    reused += 1;
                    p
                }
                None => self.position_at(body, self.values(&pyr, u, l), i, l),
            });
        }
        let t3 = Instant::now();
        let coefficient_reads: u64 = levels.iter().map(|&l| 8 * (l as u64 + 1)).sum();
        let stats = RenderStats {
            vertices: n,
            visible: visible.iter().filter(|&&v| v).count(),
            at_full_level: per_level[nmax as usize],
            per_level,
            coefficient_reads,
            coefficient_reads_full: 8 * (nmax as u64 + 1) * n as u64,
            // The probe and exact evaluations, less what the displayed surface reused.
            visibility_reads: (8 * (probe as u64 + 1) * n as u64 + 8 * (nmax as u64 + 1) * exact_evaluations as u64)
                .saturating_sub(levels.iter().zip(0..n).filter(|(&l, i)| (l as u32 == nmax && exact[*i].is_some()) || l as u32 == probe).map(|(&l, _)| 8 * (l as u64 + 1)).sum::<u64>()),
            reused_positions: reused,
            values_read,
            values_read_full: self.fine_values,
            pyramid_values,
            detail_values,
            exact_facing_evaluations: exact_evaluations,
            pyramid_seconds: (t1 - t0).as_secs_f64(),
            visibility_seconds: (t2 - t1).as_secs_f64(),
            evaluation_seconds: (t3 - t2).as_secs_f64(),
            total_seconds: (t3 - t0).as_secs_f64(),
        };
        Ok(CameraSurface { positions, levels, visible, bound, stats })
    }
}
