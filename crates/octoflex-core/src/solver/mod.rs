//! Linear solvers: projected preconditioned conjugate gradient and a sparse direct
//! Cholesky reference.
pub mod cg;
pub mod direct;
pub mod multigrid;
pub mod vector;
pub mod warm_start;
