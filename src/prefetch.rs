//! Software prefetch of memory that the next piece of work will read: a vector env steps its
//! envs in turn, and with hundreds of worlds each env's state has left the caches by the time
//! its turn comes, so the state of env i+1 is requested while env i steps.

/// Asks the CPU to bring the bytes of `value` (a struct, or a slice's elements) into the
/// caches; a hint only (it never faults, and does nothing on other architectures).
#[inline]
pub fn prefetch<T: ?Sized>(value: &T) {
    let (start, len) = (value as *const T as *const u8, std::mem::size_of_val(value));
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        const LINE: usize = 64;
        let mut offset = 0;
        while offset < len {
            // SAFETY: prefetch is a hint that never faults, whatever the address.
            unsafe { _mm_prefetch::<_MM_HINT_T0>(start.wrapping_add(offset) as *const i8) };
            offset += LINE;
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (start, len);
}
