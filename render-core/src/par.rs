//! Parallel map over rays (rayon with the `parallel` feature, sequential
//! otherwise). Results are in index order either way, so output does not
//! depend on the thread count.

/// `(0..n).map(f)` collected in order, in parallel when enabled.
#[cfg(feature = "parallel")]
pub fn map_indexed<T: Send, F: Fn(usize) -> T + Sync + Send>(n: usize, f: F) -> Vec<T> {
    use rayon::prelude::*;
    (0..n).into_par_iter().map(f).collect()
}

/// `(0..n).map(f)` collected in order, in parallel when enabled.
#[cfg(not(feature = "parallel"))]
pub fn map_indexed<T: Send, F: Fn(usize) -> T + Sync + Send>(n: usize, f: F) -> Vec<T> {
    (0..n).map(f).collect()
}

/// Fallible version of [`map_indexed`]: the first error (in index order
/// when sequential; some error when parallel) is returned.
pub fn try_map_indexed<T: Send, E: Send, F: Fn(usize) -> Result<T, E> + Sync + Send>(
    n: usize,
    f: F,
) -> Result<Vec<T>, E> {
    map_indexed(n, f).into_iter().collect()
}
