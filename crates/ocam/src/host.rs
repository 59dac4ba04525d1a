//! Host services behind `std`: splitting work over the cores and atomic file writes.

use std::io::Write as _;
use std::path::Path;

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

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename, so that
/// `path` is either the old file or the complete new one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let name = path.file_name().ok_or_else(|| {
        std::io::Error::new(std::io::ErrorKind::InvalidInput, "path has no file name")
    })?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(std::format!(".{}.tmp", std::process::id()));
    let tmp = dir.join(tmp_name);
    let result = (|| {
        let mut file = std::fs::File::create(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}
