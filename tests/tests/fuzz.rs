//! The fuzz targets of `tests/fuzz.rs`: mutated cache files and `.glb` files give `Ok` or
//! `Err`, never a panic, within the stated memory bound. `RELUME_FUZZ_CASES` sets the cases
//! per reader (`cargo xtask fuzz --cases N`), `RELUME_FUZZ_SEED` the seed.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The system allocator, counting the bytes live and their peak since the last reset.
struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: forwarded unchanged to the system allocator.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            let live = LIVE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
            PEAK.fetch_max(live, Ordering::Relaxed);
        }
        p
    }
    unsafe fn dealloc(&self, p: *mut u8, layout: Layout) {
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        // SAFETY: `p` came from `alloc` with this layout.
        unsafe { System.dealloc(p, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// The peak counts all threads: one fuzz target at a time.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// Memory live during a case, beyond what was live when it started.
static BASE: AtomicUsize = AtomicUsize::new(0);

fn memory() -> tests::fuzz::Memory {
    tests::fuzz::Memory {
        reset: || {
            let live = LIVE.load(Ordering::Relaxed);
            BASE.store(live, Ordering::Relaxed);
            PEAK.store(live, Ordering::Relaxed);
        },
        peak: || PEAK.load(Ordering::Relaxed).saturating_sub(BASE.load(Ordering::Relaxed)),
    }
}

fn cases() -> u32 {
    std::env::var("RELUME_FUZZ_CASES").ok().and_then(|c| c.parse().ok()).unwrap_or(tests::fuzz::DEFAULT_CASES)
}

fn seed() -> u64 {
    std::env::var("RELUME_FUZZ_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(0x5eed)
}

fn check(name: &str, report: tests::fuzz::FuzzReport) {
    eprintln!(
        "{name}: {} cases, {} accepted, {} rejected, peak {:.1} MB live for a {:.1} MB input",
        report.cases,
        report.accepted,
        report.rejected,
        report.peak_bytes as f64 / 1e6,
        report.peak_input_len as f64 / 1e6
    );
    assert!(report.failures.is_empty(), "{name} (seed {}):\n{}", seed(), report.failures.join("\n"));
    // Most mutations must be caught; a reader that accepts everything checks nothing.
    assert!(
        report.rejected > report.cases / 2,
        "{name}: only {} of {} mutated inputs rejected",
        report.rejected,
        report.cases
    );
}

#[test]
fn mutated_cache_files_are_rejected_cleanly() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    check("cache file", tests::fuzz::fuzz_cache_file(cases(), seed(), &memory()));
}

#[test]
fn mutated_glb_files_are_rejected_cleanly() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let scene_a = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/cornell-spheres.glb"))
        .expect("assets/cornell-spheres.glb");
    check("glb", tests::fuzz::fuzz_glb(cases(), seed(), &memory(), &scene_a));
}
