//! ProMP and DMP generation does not allocate once the workspace has seen the time grid.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use suture_lfd::{Dataset, Method, synth, train};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);
thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

// SAFETY: forwards to the system allocator; only counts.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn counted(f: impl FnOnce()) -> usize {
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(true));
    f();
    COUNTING.with(|c| c.set(false));
    ALLOCATIONS.load(Ordering::Relaxed) - before
}

#[test]
fn native_generation_does_not_allocate() {
    let tmp = tempfile::tempdir().unwrap();
    let eps = synth::insert_episodes(10, 50, 4, 0.002);
    synth::write_export(&tmp.path().join("insert.parquet"), &eps, 4.0).unwrap();
    let data = Dataset::load(tmp.path(), "insert", "primary").unwrap();
    for method in [Method::Promp, Method::Dmp] {
        let dir = tmp.path().join(method.as_str());
        train::train_native(&data, method, &dir).unwrap();
        let model = suture_lfd::load_model(&dir).unwrap();
        let t = suture_lfd::uniform_times(4000);
        let mut ws = model.workspace();
        let mut q = vec![0.0; 4000 * 10];
        let mut std = vec![0.0; 4000 * 10];
        let c = &data.demos[0].condition;
        // Setup call: sizes the basis cache.
        model
            .generate_into(c, &t, &mut ws, &mut q, Some(&mut std))
            .unwrap();
        let n = counted(|| {
            for _ in 0..3 {
                model
                    .generate_into(c, &t, &mut ws, &mut q, Some(&mut std))
                    .unwrap();
                model.generate_into(c, &t, &mut ws, &mut q, None).unwrap();
            }
        });
        assert_eq!(n, 0, "{} allocated {n} times", method.as_str());
    }
}
