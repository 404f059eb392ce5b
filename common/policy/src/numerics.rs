//! Constants that every path through the network (composed tensors, the
//! fused kernels, the plain-array decoder) must share, kept apart so that
//! the kernels need not import the modules that call them.

/// The log-probability reported for infeasible nodes: -inf for every purpose
/// (exp of it is exactly 0 in f32) while keeping arithmetic finite.
pub const MASKED: f32 = -1e9;

/// The normalisations' variance stabiliser.
pub const NORM_EPS: f32 = 1e-5;
