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

/// Fills `out` in pieces of `size` bytes (the last may be shorter):
/// `f(i, piece)` for piece `i`, in parallel when enabled. On failure, the
/// error of the first failing piece in order (whatever the thread count).
#[cfg(feature = "parallel")]
pub fn fill_pieces<E: Send, F: Fn(usize, &mut [u8]) -> Result<(), E> + Sync + Send>(
    out: &mut [u8],
    size: usize,
    f: F,
) -> Result<(), E> {
    use rayon::prelude::*;
    match out
        .par_chunks_mut(size.max(1))
        .enumerate()
        .filter_map(|(i, piece)| f(i, piece).err().map(|e| (i, e)))
        .min_by_key(|(i, _)| *i)
    {
        Some((_, e)) => Err(e),
        None => Ok(()),
    }
}

/// Fills `out` in pieces of `size` bytes (the last may be shorter):
/// `f(i, piece)` for piece `i`, in parallel when enabled. On failure, the
/// error of the first failing piece in order (whatever the thread count).
#[cfg(not(feature = "parallel"))]
pub fn fill_pieces<E: Send, F: Fn(usize, &mut [u8]) -> Result<(), E> + Sync + Send>(
    out: &mut [u8],
    size: usize,
    f: F,
) -> Result<(), E> {
    out.chunks_mut(size.max(1))
        .enumerate()
        .try_for_each(|(i, piece)| f(i, piece))
}

/// `(a(), b())`, in parallel when enabled.
pub fn join<A: Send, B: Send>(
    a: impl FnOnce() -> A + Send,
    b: impl FnOnce() -> B + Send,
) -> (A, B) {
    #[cfg(feature = "parallel")]
    {
        rayon::join(a, b)
    }
    #[cfg(not(feature = "parallel"))]
    {
        (a(), b())
    }
}

/// Sets the threads the renderer uses to `n` (rayon's global pool), once,
/// before any rendering: a later call, or one after the pool started, is
/// refused. Without `parallel` only 1 is taken.
pub fn set_threads(n: usize) -> Result<(), String> {
    #[cfg(feature = "parallel")]
    {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n.max(1))
            .build_global()
            .map_err(|e| format!("the renderer's threads are set already: {e}"))
    }
    #[cfg(not(feature = "parallel"))]
    {
        if n == 1 {
            Ok(())
        } else {
            Err("this build renders on one thread".into())
        }
    }
}

/// Threads the renderer uses (rayon's pool size, or 1 without `parallel`).
pub fn threads() -> usize {
    #[cfg(feature = "parallel")]
    {
        rayon::current_num_threads()
    }
    #[cfg(not(feature = "parallel"))]
    {
        1
    }
}
