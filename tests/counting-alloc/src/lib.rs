//! A counting global allocator for tests that prove code allocates nothing (the kinematics after
//! `Robot::workspace()`, the control loop's ticks, the CRTK backend's reads and writes). It
//! counts per thread, so tests running in parallel do not see each other's allocations.
//!
//! A test binary installs it and reads the count around the code under test:
//!
//! ```ignore
//! #[global_allocator]
//! static GLOBAL: suture_counting_alloc::Counting = suture_counting_alloc::Counting;
//!
//! let before = suture_counting_alloc::allocations();
//! // ... the code that must not allocate ...
//! assert_eq!(suture_counting_alloc::allocations() - before, 0);
//! ```
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// The system allocator, counting this thread's allocations and reallocations.
#[derive(Debug, Clone, Copy, Default)]
pub struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: forwards every call to the system allocator unchanged; it only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // A thread being torn down has no counter left; not counting there is safe.
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: the caller's contract for `alloc` is the system allocator's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System` through this allocator.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: `ptr` came from `System` through this allocator.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Allocations (and reallocations) of this thread so far, when [`Counting`] is the global
/// allocator.
pub fn allocations() -> usize {
    ALLOCATIONS.with(Cell::get)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[global_allocator]
    static GLOBAL: Counting = Counting;

    /// The count sees an allocation and a reallocation, and nothing where nothing allocates:
    /// the allocation-free proofs that rely on it can fail.
    #[test]
    fn it_counts_allocations_and_nothing_else() {
        let before = allocations();
        let x = std::hint::black_box(3.0f64).sqrt();
        assert_eq!(allocations(), before, "{x}");
        let mut v: Vec<u64> = Vec::with_capacity(4);
        assert_eq!(allocations(), before + 1);
        v.extend(0..64);
        assert!(allocations() >= before + 2, "a growth reallocates");
        drop(v);
    }
}
