//! Constants that every path through the network (composed tensors, the
//! fused kernels, the plain-array decoder) must share, and the decoding's one
//! renormalisation, kept apart so that the kernels and the decoding's
//! modifiers need not import the modules that call them.

/// The log-probability reported for infeasible nodes: -inf for every purpose
/// (exp of it is exactly 0 in f32) while keeping arithmetic finite.
pub const MASKED: f32 = -1e9;

/// The normalisations' variance stabiliser.
pub const NORM_EPS: f32 = 1e-5;

/// In place: `x <- k x - log sum exp(k x)` (the log-sum-exp taken from the
/// largest), the log-probabilities of the distribution proportional to
/// exp(k x): a temperature 1 / k, or with k = 1 a renormalisation after
/// terms were added to `x`.
pub fn scale_and_renormalise(log_probs: &mut [f32], k: f32) {
    let top = log_probs.iter().fold(f32::NEG_INFINITY, |m, &x| m.max(x)) * k;
    let norm: f32 = log_probs.iter().map(|&x| (x * k - top).exp()).sum();
    let shift = top + norm.ln();
    for x in log_probs.iter_mut() {
        *x = *x * k - shift;
    }
}
