//! [`par_map`] and [`par_fill`]: CPU work split over the machine's cores, for the few CPU
//! stages that run while the device is idle (on a software adapter its cores are free then).

/// `f` over `items` on up to as many threads as the machine has cores, contiguous chunks per
/// thread, results in item order (so they do not depend on the threads). Meant for items of
/// at least tens of microseconds each: a thread costs about that to start.
pub fn par_map<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    let threads = threads_for(items.len());
    if threads <= 1 {
        return items.iter().map(&f).collect();
    }
    let chunk = items.len().div_ceil(threads);
    std::thread::scope(|s| {
        let handles: Vec<_> = items
            .chunks(chunk)
            .map(|c| {
                let f = &f;
                s.spawn(move || c.iter().map(f).collect::<Vec<R>>())
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect()
    })
}

/// `f(start, part)` over `items` cut into one contiguous part per core (`start` is the part's
/// first index), in place: for filling a large output buffer element by element.
pub fn par_fill<T: Send>(items: &mut [T], f: impl Fn(usize, &mut [T]) + Sync) {
    let threads = threads_for(items.len());
    if threads <= 1 {
        f(0, items);
        return;
    }
    let chunk = items.len().div_ceil(threads);
    std::thread::scope(|s| {
        for (k, part) in items.chunks_mut(chunk).enumerate() {
            let f = &f;
            s.spawn(move || f(k * chunk, part));
        }
    });
}

/// Threads for `len` items: one per core, never more than the items.
fn threads_for(len: usize) -> usize {
    std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(len)
}

#[cfg(test)]
mod tests {
    use super::{par_fill, par_map};

    #[test]
    fn every_part_is_filled_with_its_own_indices() {
        let mut v = vec![0usize; 1001];
        par_fill(&mut v, |start, part| {
            for (i, x) in part.iter_mut().enumerate() {
                *x = start + i;
            }
        });
        assert!(v.iter().enumerate().all(|(i, &x)| x == i));
        par_fill(&mut [] as &mut [usize], |_, _| {});
    }

    #[test]
    fn results_come_in_item_order() {
        let items: Vec<u64> = (0..1000).collect();
        let out = par_map(&items, |&v| v * v);
        assert_eq!(out, items.iter().map(|v| v * v).collect::<Vec<_>>());
        assert!(par_map(&[] as &[u64], |&v| v).is_empty());
    }
}
