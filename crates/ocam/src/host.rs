//! Host services behind `std`: splitting work over the cores with rayon, on the caller's pool
//! (the global one unless the call runs inside `ThreadPool::install`).

use rayon::prelude::*;

/// Calls `f` on matching chunks of `input` and `output` (split at the same item indices), one
/// chunk per thread of the current rayon pool, never smaller than `min_chunk` items.
pub(crate) fn par_zip<A: Sync, B: Send>(
    input: &[A],
    output: &mut [B],
    min_chunk: usize,
    f: impl Fn(&[A], &mut [B]) + Sync,
) {
    let chunk = input
        .len()
        .div_ceil(rayon::current_num_threads())
        .max(min_chunk)
        .max(1);
    input
        .par_chunks(chunk)
        .zip(output.par_chunks_mut(chunk))
        .for_each(|(a, b)| f(a, b));
}

/// Calls `f(first_row, rows)` on bands of whole rows of `output` (`row_len` items a row), one
/// band per thread of the current rayon pool.
pub(crate) fn par_rows<B: Send>(
    output: &mut [B],
    row_len: usize,
    f: impl Fn(usize, &mut [B]) + Sync,
) {
    let rows = output.len() / row_len.max(1);
    let band = rows.div_ceil(rayon::current_num_threads()).max(1);
    output
        .par_chunks_mut(band * row_len.max(1))
        .enumerate()
        .for_each(|(i, chunk)| f(i * band, chunk));
}
