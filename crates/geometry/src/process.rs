//! What relume's binaries set up for their process before anything else: a check that the
//! CPU runs the build's instructions, and an allocator that keeps freed memory.

/// Whether this CPU runs the instructions the build was compiled for. The workspace builds
/// for x86-64-v3 (AVX2, FMA; `.cargo/config.toml`): a binary started on an older x86-64
/// CPU says so instead of dying on an illegal instruction. Call it first thing in `main`.
pub fn cpu_supported() -> Result<(), String> {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    if !(std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")) {
        return Err("this build of relume needs an x86-64-v3 CPU (AVX2 and FMA, 2013 or later); \
             rebuild it with RUSTFLAGS=\"-C target-cpu=x86-64\""
            .to_owned());
    }
    Ok(())
}

/// Makes the allocator keep freed memory for the next allocation instead of returning it to
/// the system. A frame allocates ~170 MB of per-pixel buffers (G-buffer, guides, sums) and
/// frees them after the next; glibc maps each such block afresh (blocks above its mmap
/// threshold) and unmaps it on free, so every frame paid ~40k page faults of zeroed pages
/// (8 ms of scene b's 84 ms camera move, `docs/CHOICES.md`). With the threshold at its
/// maximum (32 MiB) and trimming off, the heap keeps them. A process-wide setting: for the
/// binaries' `main`, not for the libraries. No effect outside glibc.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; called before other threads exist.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
    }
}
