//! Integer lattice keys, and the order of a cell's 8 corners with their trilinear weights.
//!
//! Every vertex and cell is named by integer coordinates packed in one `u64`
//! (`i | j << 21 | k << 42`), so levels up to 20 fit. Vertices use fine-lattice
//! coordinates `∈ [0, 2^Nmax]`; cells of level `l` use their own coordinates `∈ [0, 2^l)`.

pub const MAX_SUPPORTED_LEVEL: u32 = 20;
const MASK: u64 = (1 << 21) - 1;

#[inline]
pub fn pack(i: u32, j: u32, k: u32) -> u64 {
    (i as u64) | ((j as u64) << 21) | ((k as u64) << 42)
}

#[inline]
pub fn unpack(key: u64) -> [u32; 3] {
    [(key & MASK) as u32, ((key >> 21) & MASK) as u32, ((key >> 42) & MASK) as u32]
}

/// Level of a fine-lattice vertex: the smallest `l` for which all coordinates are
/// multiples of `2^(nmax - l)`.
#[inline]
pub fn vertex_level(c: [u32; 3], nmax: u32) -> u32 {
    let or = c[0] | c[1] | c[2];
    if or == 0 {
        return 0;
    }
    let tz = or.trailing_zeros().min(nmax);
    nmax - tz
}

/// Offsets of the 8 corners of a cell, local node `a = ix + 2 iy + 4 iz`.
#[inline]
pub fn corner_offset(a: usize) -> [u32; 3] {
    [(a & 1) as u32, ((a >> 1) & 1) as u32, ((a >> 2) & 1) as u32]
}

/// Trilinear weights of the corners `a = ix + 2 iy + 4 iz` of a cell at unit-cell local
/// coordinates `t ∈ [0,1]³` (the hexahedron's shape functions `N_a` at `ξ = 2t − 1`).
#[inline]
pub fn trilinear_weights(t: [f64; 3]) -> [f64; 8] {
    let mut w = [0.0; 8];
    for (a, wa) in w.iter_mut().enumerate() {
        let mut v = 1.0;
        for c in 0..3 {
            v *= if (a >> c) & 1 == 1 { t[c] } else { 1.0 - t[c] };
        }
        *wa = v;
    }
    w
}
