//! The learner's and the actors' allocator: mimalloc, set to keep the memory
//! that the program frees.
//!
//! Why: a training step allocates and frees the same large tensors every
//! step (hundreds of MB at pdp80). glibc's malloc returned them to the OS at
//! once; mimalloc keeps freed blocks, but by default still purges (decommits)
//! memory unused for a second, and a pdp80 step takes seconds, so every step
//! faulted its buffers in again and the kernel zeroed them (`clear_page_rep`,
//! 6 % of a pdp80 training step in `perf`). With purging off the memory is
//! reused from step to step: pdp80 `learner bench --what train` 12.35 -> 13.45
//! and 12.59 -> 13.52 instances/s in two A/B pairs (peak RSS 485 -> 500 MiB),
//! pdp20 train 167 -> 174, pdp20 greedy 535 -> 552, pdp80 rollout 53.3 -> 54.4.
//! The cost: memory freed after a peak stays with the process; for a learner
//! or actor that repeats the same step that peak is its working set anyway.

/// The allocator type: `#[global_allocator] static GLOBAL: MiMalloc = MiMalloc;`
/// in a binary, then [`keep_freed_memory`] first thing in `main`.
pub use mimalloc::MiMalloc;

/// `mi_option_purge_delay`: its index in `mi_option_e` of the mimalloc (v3)
/// that libmimalloc-sys 0.1.49 bundles, which names no constant for it. The
/// test below reads the option's documented default back through this index.
const PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Never purge freed memory back to the OS (purge delay -1, mimalloc's
/// "no purging at all"). Takes effect for memory freed from then on.
pub fn keep_freed_memory() {
    // SAFETY: sets a global integer option; mimalloc reads it when purging.
    unsafe { libmimalloc_sys::mi_option_set(PURGE_DELAY, -1) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_purge_delay_index_names_the_purge_delay_option() {
        // SAFETY: reads a global integer option.
        let get = || unsafe { libmimalloc_sys::mi_option_get(PURGE_DELAY) };
        // mimalloc v3's default purge delay is 1000 ms; no other option
        // defaults to it, so a wrong index (another version's enum) fails here.
        // (The test binary itself allocates with the system allocator, and
        // no test before this one sets the option.)
        let default = get();
        assert_eq!(default, 1000, "option {PURGE_DELAY} is not mi_option_purge_delay");
        keep_freed_memory();
        assert_eq!(get(), -1);
    }
}
