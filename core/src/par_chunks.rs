//! Independent work (slices, rows, vertices) split into contiguous chunks on the caller's rayon pool: results
//! come back in the items' order and each task reads its memory in order. The pool is whichever the caller
//! runs in (`ThreadPool::install`): the global one in the CLI, a worker's share of the cores in the server.

use rayon::prelude::*;

/// How many items each task takes: `items` split over the pool's threads, in whole `unit`s (rows, planes),
/// never fewer than `min_units` units a task (below that a task costs more than it saves).
fn chunk_len(items: usize, unit: usize, min_units: usize) -> usize {
    let unit = unit.max(1);
    let units = items.div_ceil(unit);
    let threads = rayon::current_num_threads().max(1);
    units.div_ceil(threads).max(min_units).max(1) * unit
}

/// `f(first, chunk)` over contiguous chunks of `items`, in whole `unit`s and at least `min_units` of them each,
/// on the current pool (`first`: the index of the chunk's first item); one result per chunk, in order. A
/// task's panic is passed on as it was.
pub fn map_chunks<T: Sync, R: Send>(
    items: &[T],
    unit: usize,
    min_units: usize,
    f: impl Fn(usize, &[T]) -> R + Sync,
) -> Vec<R> {
    let per = chunk_len(items.len(), unit, min_units);
    if items.len() <= per {
        return vec![f(0, items)];
    }
    items
        .par_chunks(per)
        .enumerate()
        .map(|(c, chunk)| f(c * per, chunk))
        .collect()
}

/// `f(first, chunk)` over contiguous chunks of `out`, in whole `unit`s and at least `min_units` of them each,
/// on the current pool; one result per chunk, in order.
pub fn fill_chunks<T: Send, R: Send>(
    out: &mut [T],
    unit: usize,
    min_units: usize,
    f: impl Fn(usize, &mut [T]) -> R + Sync,
) -> Vec<R> {
    let per = chunk_len(out.len(), unit, min_units);
    if out.len() <= per {
        return vec![f(0, out)];
    }
    out.par_chunks_mut(per)
        .enumerate()
        .map(|(c, chunk)| f(c * per, chunk))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunks_cover_the_items_in_order_in_whole_units() {
        let items: Vec<usize> = (0..1000).collect();
        for (unit, min_units) in [(1, 1), (7, 1), (10, 30), (1, 5000), (1000, 1), (3, 1)] {
            let parts = map_chunks(&items, unit, min_units, |first, chunk| {
                assert_eq!(chunk[0], first);
                assert!(first % unit == 0);
                chunk.to_vec()
            });
            assert_eq!(parts.concat(), items, "unit {unit}, at least {min_units}");
            let mut out = vec![0usize; 1000];
            let firsts = fill_chunks(&mut out, unit, min_units, |first, chunk| {
                for (o, i) in chunk.iter_mut().zip(first..) {
                    *o = i;
                }
                first
            });
            assert_eq!(out, items);
            assert_eq!(firsts[0], 0);
            assert!(firsts.windows(2).all(|w| w[0] < w[1]));
        }
        assert_eq!(map_chunks(&[] as &[u8], 1, 1, |_, c| c.len()), vec![0]);
    }

    #[test]
    fn chunks_follow_the_callers_pool() {
        let items = vec![0u8; 10_000];
        for threads in [1, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let parts = pool.install(|| map_chunks(&items, 1, 1, |_, c| c.len()));
            assert_eq!(parts.len(), threads);
            assert_eq!(parts.iter().sum::<usize>(), items.len());
        }
    }

    #[test]
    #[should_panic(expected = "a worker's own message")]
    fn a_workers_panic_is_passed_on() {
        let items = vec![0u8; 1 << 16];
        map_chunks(&items, 1, 1, |first, _| {
            if first > 0 || rayon::current_num_threads() == 1 {
                panic!("a worker's own message");
            }
        });
    }
}
