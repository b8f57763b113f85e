//! Independent work (slices, rows, vertices) split over the machine's cores: each thread takes one contiguous
//! chunk, so results come back in the items' order and a thread's memory is read in order.

/// How many items each thread takes: `items` split over the cores, in whole `unit`s (rows, planes), never
/// fewer than `min_units` units a thread (below that a thread costs more than it saves).
fn chunk_len(items: usize, unit: usize, min_units: usize) -> usize {
    let unit = unit.max(1);
    let units = items.div_ceil(unit);
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    units.div_ceil(threads).max(min_units).max(1) * unit
}

/// Waits for a worker, passing its panic on as it was.
fn join<R>(worker: std::thread::ScopedJoinHandle<'_, R>) -> R {
    worker
        .join()
        .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
}

/// `f(first, chunk)` over contiguous chunks of `items`, in whole `unit`s and at least `min_units` of them each,
/// on all cores (`first`: the index of the chunk's first item); one result per chunk, in order.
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
    let f = &f;
    std::thread::scope(|scope| {
        let workers: Vec<_> = items
            .chunks(per)
            .enumerate()
            .map(|(c, chunk)| scope.spawn(move || f(c * per, chunk)))
            .collect();
        workers.into_iter().map(join).collect()
    })
}

/// `f(first, chunk)` over contiguous chunks of `out`, in whole `unit`s and at least `min_units` of them each,
/// on all cores; one result per chunk, in order.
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
    let f = &f;
    std::thread::scope(|scope| {
        let workers: Vec<_> = out
            .chunks_mut(per)
            .enumerate()
            .map(|(c, chunk)| scope.spawn(move || f(c * per, chunk)))
            .collect();
        workers.into_iter().map(join).collect()
    })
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
    #[should_panic(expected = "a worker's own message")]
    fn a_workers_panic_is_passed_on() {
        let items = vec![0u8; 1 << 16];
        map_chunks(&items, 1, 1, |first, _| {
            if first > 0 || std::thread::available_parallelism().map_or(1, |n| n.get()) == 1 {
                panic!("a worker's own message");
            }
        });
    }
}
