//! A per-thread ceiling on single allocations, for parsers that reserve what a header declares before reading
//! it (dicom-parser does, through `try_reserve_exact`, and turns a refused reservation into an error). Inside
//! [`with_cap`] a binary that installs [`CappedAllocator`] refuses any one allocation above the cap, so a 1 kB
//! file claiming a 2 GB value is an error, not a 2 GB reservation. Without the allocator installed the cap does
//! nothing; carina's binaries, its fuzz targets and the fuzz regression test install it.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    // Const-initialised and without a destructor: reading it from the allocator never allocates.
    static CAP: Cell<usize> = const { Cell::new(usize::MAX) };
}

fn current() -> usize {
    CAP.try_with(Cell::get).unwrap_or(usize::MAX)
}

/// Runs `f` with single allocations on this thread limited to `bytes`.
pub fn with_cap<T>(bytes: usize, f: impl FnOnce() -> T) -> T {
    struct Restore(usize);
    impl Drop for Restore {
        fn drop(&mut self) {
            let _ = CAP.try_with(|c| c.set(self.0));
        }
    }
    let _restore = Restore(CAP.with(|c| c.replace(bytes)));
    f()
}

/// The system allocator, refusing single allocations above the current thread's cap.
pub struct CappedAllocator;

// SAFETY: every call is forwarded to `System` unchanged, except that some return null, which `GlobalAlloc`
// allows (the caller handles the failure).
unsafe impl GlobalAlloc for CappedAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.size() > current() {
            return std::ptr::null_mut();
        }
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if layout.size() > current() {
            return std::ptr::null_mut();
        }
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > current() {
            return std::ptr::null_mut();
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}
