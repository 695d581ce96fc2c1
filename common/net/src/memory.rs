//! How the process's C allocator treats the tensors libtorch frees (libtorch's CPU tensors
//! come from the C allocator, glibc's `malloc` here).
//!
//! By default glibc maps every allocation above its mmap threshold (128 KB, raised toward at
//! most 32 MB as mapped blocks are freed) with `mmap` of its own, unmaps it on `free`, and
//! gives the top of the heap back to the kernel once more than twice that threshold lies
//! free there. The PPO update allocates and frees the same large activations and gradients
//! in every minibatch, so every one of them came back as fresh zeroed pages: on
//! `configs/experiments/recipe-walk.toml` page faults and `munmap` were 29 % of a training run's
//! samples (`perf`). Raising the threshold to its maximum (32 MB) was not enough for the
//! `paper` preset, whose graph activations are 50-60 MB apiece (118,000 GSSG edges of a
//! block x 128 floats): the kernel's page faults were 47 % of the samples of the GSSG
//! encoder's forward and backward, which took 7.0 s against 3.0 s with mapping disabled.
//! So glibc is told never to map a block of its own (`M_MMAP_MAX` 0: every allocation comes
//! from the heap) and never to trim the heap: freed blocks are reused, and the process keeps
//! its peak heap (the block's tensors, a few hundred MB for the recipe's, a few GB for the
//! `paper` preset's) until it exits.

use std::sync::Once;

/// Free memory at the top of the heap above which glibc trims it: 1 GiB, never in practice.
const TRIM_THRESHOLD: i32 = 1 << 30;

/// Sets the allocator's thresholds once per process (called when a network is built); a
/// no-op where the C library is not glibc.
pub fn keep_freed_tensors() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        #[cfg(all(target_os = "linux", target_env = "gnu"))]
        unsafe {
            // mallopt returns 1 on success; on failure glibc keeps its defaults, which are
            // only slower.
            let ok = libc::mallopt(libc::M_MMAP_MAX, 0) == 1 && libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1;
            if !ok {
                tracing::warn!(target: "essg_net", "mallopt refused the allocator thresholds; freed tensors go back to the kernel");
            }
        }
    });
}
