//! Work over the cores, on the current rayon pool: the global one, or the caller's when the
//! call runs inside `rayon::ThreadPool::install`. Every item depends only on its own index, so
//! results do not depend on the thread count.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use rayon::prelude::*;

/// Threads of the current rayon pool.
pub fn threads() -> usize {
    rayon::current_num_threads()
}

/// Runs `f(first_item, chunk)` over `out` split into at most [`threads`] pieces of whole
/// `unit`-sized items.
pub fn par_chunks<T: Send>(out: &mut [T], unit: usize, f: impl Fn(usize, &mut [T]) + Sync) {
    let unit = unit.max(1);
    let per = (out.len() / unit).div_ceil(threads()).max(1);
    out.par_chunks_mut(per * unit)
        .enumerate()
        .for_each(|(i, chunk)| f(i * per, chunk));
}

/// Runs `job(i)` for every `i` in `0..n` on [`threads`] workers that take the next index as they
/// finish, calling `progress` after each success; returns the results in index order. The
/// first error (in time) stops the workers before their next index and is the one returned.
///
/// # Errors
/// The first error of `job`.
pub fn par_frames<T: Send, E: Send>(
    n: usize,
    job: impl Fn(usize) -> Result<T, E> + Sync,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<T>, E> {
    let next = AtomicUsize::new(0);
    let failure = Mutex::new(None::<E>);
    let done = Mutex::new(Vec::with_capacity(n));
    rayon::scope(|s| {
        for _ in 0..threads().min(n) {
            s.spawn(|_| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= n {
                        break;
                    }
                    match job(i) {
                        Ok(v) => done.lock().unwrap_or_else(|p| p.into_inner()).push((i, v)),
                        Err(e) => {
                            next.store(n, Ordering::Relaxed);
                            failure
                                .lock()
                                .unwrap_or_else(|p| p.into_inner())
                                .get_or_insert(e);
                            break;
                        }
                    }
                    progress();
                }
            });
        }
    });
    if let Some(e) = failure.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e);
    }
    let mut done = done.into_inner().unwrap_or_else(|p| p.into_inner());
    done.sort_by_key(|(i, _)| *i);
    Ok(done.into_iter().map(|(_, v)| v).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_error_stops_every_worker_and_is_the_one_returned() {
        let started = AtomicUsize::new(0);
        let result = par_frames(
            1000,
            |i| {
                started.fetch_add(1, Ordering::Relaxed);
                if i == 0 {
                    return Err(format!("item {i} failed"));
                }
                std::thread::sleep(std::time::Duration::from_millis(2));
                if i == 500 {
                    return Err("item 500 failed too".into());
                }
                Ok(i)
            },
            &|| {},
        );
        assert_eq!(result.unwrap_err(), "item 0 failed");
        // Each other worker finishes the item it holds, then stops.
        assert!(started.load(Ordering::Relaxed) < 20, "{started:?}");
        let all: Result<Vec<usize>, String> = par_frames(10, |i| Ok(i * 2), &|| {});
        assert_eq!(all.unwrap(), (0..10).map(|i| 2 * i).collect::<Vec<_>>());
    }

    #[test]
    fn chunks_cover_every_item_once_on_any_pool() {
        for threads in [1, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let mut out = vec![0usize; 7 * 5];
            pool.install(|| {
                par_chunks(&mut out, 5, |first, chunk| {
                    for (k, v) in chunk.iter_mut().enumerate() {
                        *v = first * 5 + k;
                    }
                });
            });
            assert_eq!(out, (0..35).collect::<Vec<_>>());
        }
    }
}
