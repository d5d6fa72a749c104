//! glibc's allocator in the interpreter that imports the extension: a fixed mmap threshold.
//!
//! glibc serves a block from `M_MMAP_THRESHOLD` up by its own mapping, returned to the
//! system when freed, and smaller ones from its arenas (one per thread, up to eight per
//! core), whose freed space stays resident until a trim. The threshold starts at 128 KiB
//! and rises to the size of each larger mapped block freed, up to 32 MiB: after the set-up
//! of a large body (its coarse levels are tens of MiB) every vector a step allocates comes
//! from the arenas of the rayon threads, and the resident set drifts a hundred MiB above
//! the memory in use (`docs/bench/bench-memory.md`, the liver at Nmax 7). Fixed at 4 MiB,
//! the threshold no longer moves: the vectors of a large body (from about 175 000 nodes) are
//! mapped and unmapped, smaller ones stay in the arenas as before.

/// `M_MMAP_THRESHOLD` of glibc's `mallopt` (malloc.h).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const M_MMAP_THRESHOLD: i32 = -3;

/// The fixed threshold, bytes.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
const THRESHOLD: i32 = 4 << 20;

/// Fixes glibc's mmap threshold (see the module docs), unless the user chose one with
/// `MALLOC_MMAP_THRESHOLD_`; nothing on other C libraries.
pub fn fix_mmap_threshold() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        extern "C" {
            fn mallopt(param: i32, value: i32) -> i32;
        }
        if std::env::var_os("MALLOC_MMAP_THRESHOLD_").is_none() {
            // SAFETY: mallopt only sets a tuning parameter of the allocator; any value is valid.
            unsafe {
                mallopt(M_MMAP_THRESHOLD, THRESHOLD);
            }
        }
    }
}
