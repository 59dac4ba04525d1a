//! Host services behind `std`: splitting work over the cores.

/// Worker threads to use: the machine's available parallelism.
pub(crate) fn threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Calls `f` on matching chunks of `input` and `output` (split at the same item indices), one
/// chunk per thread, never smaller than `min_chunk` items.
pub(crate) fn par_zip<A: Sync, B: Send>(
    input: &[A],
    output: &mut [B],
    min_chunk: usize,
    f: impl Fn(&[A], &mut [B]) + Sync,
) {
    let chunk = input.len().div_ceil(threads()).max(min_chunk).max(1);
    if chunk >= input.len() {
        return f(input, output);
    }
    std::thread::scope(|s| {
        for (a, b) in input.chunks(chunk).zip(output.chunks_mut(chunk)) {
            let f = &f;
            s.spawn(move || f(a, b));
        }
    });
}

/// Calls `f(first_row, rows)` on bands of whole rows of `output` (`row_len` items a row), one
/// band per thread.
pub(crate) fn par_rows<B: Send>(
    output: &mut [B],
    row_len: usize,
    f: impl Fn(usize, &mut [B]) + Sync,
) {
    let rows = output.len() / row_len.max(1);
    let band = rows.div_ceil(threads()).max(1);
    if band >= rows {
        return f(0, output);
    }
    std::thread::scope(|s| {
        for (i, chunk) in output.chunks_mut(band * row_len).enumerate() {
            let f = &f;
            s.spawn(move || f(i * band, chunk));
        }
    });
}
