//! Keeps glibc from returning large activation buffers to the OS after every update.
//!
//! libtorch frees and re-allocates the same multi-megabyte buffers each update; with glibc's defaults each of
//! them is an mmap and munmap, and every touch of fresh pages is a page fault (measured on the PyTorch port in
//! algorithm.md: up to 3.8 s of kernel time per update). Raising the mmap and trim thresholds keeps them in
//! the heap for reuse.
pub fn keep_buffers() {
    const LARGE: libc::c_int = 1 << 30;
    // Safety: mallopt only changes allocator parameters; glibc accepts these at any time.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, LARGE);
        libc::mallopt(libc::M_TRIM_THRESHOLD, LARGE);
    }
}
