//! Minimum accumulated-cost path on a cost grid (Dijkstra, 8-connected).
//!
//! Semantics are exactly those of scikit-image `MCP_Geometric(costs, fully_connected=True)`:
//! the cost of a move from cell `a` to its 8-neighbour `b` is
//!
//! ```text
//! c(a → b) = (cost[a] + cost[b]) / 2 · ℓ,     ℓ = 1 (axial) or √2 (diagonal)
//! ```
//!
//! and the cost of a path is the sum over its moves (the start contributes nothing by
//! itself, so a one-cell path costs 0). Cells with cost `+∞` (see
//! [`super::cost::FORBIDDEN_COST`]) are impassable. NaN, zero and negative costs are rejected
//! up front ([`PlanError::InvalidCost`], first offending cell in row-major order): zero costs
//! would make ties of arbitrarily long paths, negative ones break Dijkstra.
//!
//! Implementation: one flat array of `(cost, distance, parent)` per cell indexed by `u32`,
//! tentative distances in `f64`, a priority queue of `(distance bits, index)` with lazy
//! deletion (stale entries are skipped when popped; the `f64` bit pattern of a non-negative number orders
//! like the number, so the queue compares integers), and an early exit when the goal is
//! popped. The search runs on a copy framed by one forbidden cell per side, so the neighbour
//! loop has no bounds checks. Queue: an exact bucket queue (Dial's algorithm with bucket
//! width half the smallest cost, see [`BucketQueue`]; bit-identical distances, ~1.4× faster)
//! when the finite costs span at most ~23 000:1, otherwise `std`'s binary heap. Memory:
//! 24 bytes per cell plus the queue.

use super::{Cell, Grid, PlanError, cell_count, check_len};

/// √2, the length of a diagonal move.
const DIAGONAL: f64 = std::f64::consts::SQRT_2;

/// Marks "no predecessor" in the parent array.
const NO_PARENT: u32 = u32::MAX;

/// The 8 neighbour offsets `(dx, dy, length)`.
const NEIGHBOURS: [(isize, isize, f64); 8] = [
    (-1, -1, DIAGONAL),
    (0, -1, 1.0),
    (1, -1, DIAGONAL),
    (-1, 0, 1.0),
    (1, 0, 1.0),
    (-1, 1, DIAGONAL),
    (0, 1, 1.0),
    (1, 1, DIAGONAL),
];

/// A minimum-cost path.
#[derive(Debug, Clone, PartialEq)]
pub struct PathResult {
    /// Accumulated cost of the path (sum of the move costs).
    pub cost: f64,
    /// Cells from start to goal inclusive; consecutive cells are 8-neighbours.
    pub cells: Vec<Cell>,
}

/// The smallest finite cost the search accepts: above it, a move's `(a + b) / 2 · √2` and
/// every partial sum stay normal floating-point numbers (a subnormal cost of 1e-320 has a
/// few significant bits, and the search then picks paths 3× longer than the best).
pub const MIN_COST: f64 = 1e-290;
/// The largest ratio of finite costs accepted: past it a cheap move added to a path sum of
/// expensive ones is lost in rounding (f64 keeps ~16 digits; this leaves ~4 for a sum over
/// a large grid), and the path found is no longer the cheapest.
pub const MAX_COST_RATIO: f64 = 1e12;

/// Checks that every cost is `> 0` (`+∞` allowed), reporting the first offending cell, and
/// that the finite costs lie in a range the search represents exactly enough: each at least
/// [`MIN_COST`], their ratio at most [`MAX_COST_RATIO`], and small enough that no path sum
/// over the whole grid can overflow to `+∞` (which would read as "forbidden").
pub fn validate_costs(cost: &Grid<f64>) -> Result<(), PlanError> {
    check_len(cost.width, cost.height, cost.data.len())?;
    if cost.data.is_empty() {
        return Err(PlanError::EmptyGrid {
            width: cost.width,
            height: cost.height,
        });
    }
    // `!(c > 0)` is true for NaN, 0, −0 and negatives (hence the negated comparison).
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    if let Some(i) = cost.data.iter().position(|&c| !(c > 0.0)) {
        return Err(PlanError::InvalidCost {
            cell: Cell::new(i % cost.width, i / cost.width),
            value: cost.data[i],
        });
    }
    let (lo, hi) = cost
        .data
        .iter()
        .filter(|c| c.is_finite())
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), &c| {
            (lo.min(c), hi.max(c))
        });
    if hi == 0.0 {
        return Ok(());
    }
    // A path visits each cell once: its sum is below cells · √2 · the largest cost.
    let max_cost = f64::MAX / (4.0 * cost.data.len() as f64);
    if lo < MIN_COST || hi > max_cost || hi / lo > MAX_COST_RATIO {
        return Err(PlanError::CostRange {
            min: lo,
            max: hi,
            min_allowed: MIN_COST,
            max_allowed: max_cost,
            max_ratio: MAX_COST_RATIO,
        });
    }
    Ok(())
}

fn check_endpoint(cost: &Grid<f64>, cell: Cell, what: &'static str) -> Result<(), PlanError> {
    match cost.at(cell) {
        None => Err(PlanError::OutOfGrid {
            what,
            cell,
            width: cost.width,
            height: cost.height,
        }),
        Some(&c) if c.is_infinite() => Err(PlanError::ForbiddenEndpoint {
            what,
            cell,
            cost: c,
        }),
        Some(_) => Ok(()),
    }
}

/// Minimum-cost 8-connected path from `start` to `goal` (see the module docs for the cost).
///
/// Errors: empty or mis-sized grid, NaN/zero/negative cost, start or goal outside the grid or
/// on a forbidden (`+∞`) cell, goal unreachable, more than `u32::MAX − 1` cells.
pub fn shortest_path(cost: &Grid<f64>, start: Cell, goal: Cell) -> Result<PathResult, PlanError> {
    validate_costs(cost)?;
    let (lo, hi) = finite_cost_range(cost);
    match BucketQueue::for_costs(lo, hi) {
        Some(q) => shortest_path_with(cost, start, goal, q),
        None => shortest_path_with(cost, start, goal, StdBinaryHeap::new()),
    }
}

/// Smallest and largest finite cost (`(inf, 0)` when none is finite).
fn finite_cost_range(cost: &Grid<f64>) -> (f64, f64) {
    cost.data
        .iter()
        .filter(|c| c.is_finite())
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), &c| {
            (lo.min(c), hi.max(c))
        })
}

/// Priority queue used by the search: entries `(key bits, cell index)`.
pub(crate) trait Queue {
    fn push(&mut self, key: u64, value: u32);
    fn pop(&mut self) -> Option<(u64, u32)>;
}

/// Heap entry `(key bits, cell index)` ordered by key only, reversed so that
/// `std::collections::BinaryHeap` (a max-heap) pops the smallest key first. Comparing one
/// `u64` instead of a `(u64, u32)` tuple keeps the sift loops branch-light; ties need no
/// order (any minimum is a valid Dijkstra choice).
#[derive(Clone, Copy)]
pub(crate) struct Entry(u64, u32);

impl PartialEq for Entry {
    fn eq(&self, other: &Self) -> bool {
        self.0 == other.0
    }
}
impl Eq for Entry {}
impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Entry {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        other.0.cmp(&self.0)
    }
}

pub(crate) struct StdBinaryHeap(std::collections::BinaryHeap<Entry>);

impl StdBinaryHeap {
    fn new() -> Self {
        Self(std::collections::BinaryHeap::with_capacity(1024))
    }
}

impl Queue for StdBinaryHeap {
    #[inline(always)]
    fn push(&mut self, key: u64, value: u32) {
        self.0.push(Entry(key, value));
    }
    #[inline(always)]
    fn pop(&mut self) -> Option<(u64, u32)> {
        self.0.pop().map(|e| (e.0, e.1))
    }
}

pub(crate) fn shortest_path_with<Q: Queue>(
    cost: &Grid<f64>,
    start: Cell,
    goal: Cell,
    mut heap: Q,
) -> Result<PathResult, PlanError> {
    // Costs were validated by the caller (`shortest_path`).
    check_endpoint(cost, start, "start")?;
    check_endpoint(cost, goal, "goal")?;
    let n = cost.data.len();
    if n >= NO_PARENT as usize {
        return Err(PlanError::TooLarge {
            width: cost.width,
            height: cost.height,
            limit: "u32 cell indices",
        });
    }
    let w = cost.width;
    let h = cost.height;
    // Search on a copy framed by one forbidden cell per side: every real cell is then
    // "interior", so the neighbour loop needs no bounds checks and no x/y division.
    let pw = w + 2;
    let padded_len = cell_count(pw, h + 2)?;
    if padded_len >= NO_PARENT as usize {
        return Err(PlanError::TooLarge {
            width: w,
            height: h,
            limit: "u32 cell indices",
        });
    }
    let frame = Node {
        cost: f64::INFINITY,
        dist: f64::INFINITY,
        parent: NO_PARENT,
    };
    let mut nodes = vec![frame; padded_len];
    for (y, row) in cost.data.chunks_exact(w).enumerate() {
        let base = (y + 1) * pw + 1;
        for (node, &c) in nodes[base..base + w].iter_mut().zip(row) {
            node.cost = c;
        }
    }
    let to_padded = |p: Cell| ((p.y + 1) * pw + p.x + 1) as u32;
    let s = to_padded(start);
    let g = to_padded(goal);

    nodes[s as usize].dist = 0.0;
    heap.push(0.0f64.to_bits(), s);

    // Signed index offsets of the 8 neighbours in the padded grid.
    let pwi = pw as isize;
    let offsets: [(isize, f64); 8] = NEIGHBOURS.map(|(dx, dy, l)| (dy * pwi + dx, l));

    let mut reached = false;
    while let Some((bits, i)) = heap.pop() {
        let d = f64::from_bits(bits);
        let iu = i as usize;
        let ci = nodes[iu].cost;
        if d > nodes[iu].dist {
            continue; // stale entry (lazy deletion)
        }
        if i == g {
            reached = true;
            break;
        }
        for &(off, len) in &offsets {
            // In range: a popped cell is a real cell, its neighbours are real or frame.
            let j = (iu as isize + off) as usize;
            let node = &mut nodes[j];
            let cj = node.cost;
            if cj == f64::INFINITY {
                continue; // impassable (forbidden or frame)
            }
            let nd = d + (ci + cj) * 0.5 * len;
            if nd < node.dist {
                node.dist = nd;
                node.parent = i;
                heap.push(nd.to_bits(), j as u32);
            }
        }
    }
    if !reached {
        return Err(PlanError::Unreachable { start, goal });
    }

    let mut cells = Vec::new();
    let mut k = g;
    loop {
        let ku = k as usize;
        cells.push(Cell::new(ku % pw - 1, ku / pw - 1));
        if k == s {
            break;
        }
        k = nodes[ku].parent;
        // Every reached cell except the start has a parent; guard anyway so corrupt state
        // cannot loop forever or index out of bounds.
        if k == NO_PARENT || cells.len() > n {
            return Err(PlanError::Unreachable { start, goal });
        }
    }
    cells.reverse();
    Ok(PathResult {
        cost: nodes[g as usize].dist,
        cells,
    })
}

/// Per-cell search state, kept together because a relaxation touches all of it.
#[derive(Clone, Copy)]
struct Node {
    cost: f64,
    dist: f64,
    parent: u32,
}

/// Most buckets the bucket queue may use; above this the cost range is too wide and the
/// binary heap is used instead (65 536 empty `Vec`s are 1.5 MiB).
const MAX_BUCKETS: usize = 1 << 16;

/// Exact bucket queue ("Dial's algorithm" with bucket width `Δ` = half the smallest move
/// cost): the entry with distance `d` goes to bucket `⌊d / Δ⌋`, buckets are drained in
/// increasing order, entries within a bucket in any order.
///
/// Why it is exact: every move costs `w ≥ min_cost ≥ 2Δ`, so relaxing from a cell of bucket
/// `k` only ever pushes into buckets `≥ k + 1` (with a margin of a whole `Δ` against
/// floating-point rounding of `d / Δ`). Cells of the current bucket thus cannot improve each
/// other: each one's distance is final when its bucket is reached, and every relaxation still
/// starts from a final distance, so the distances are bit-for-bit those of a heap-based
/// Dijkstra. The queue is cyclic over `B = ⌈max_move / Δ⌉ + 2` buckets, since live entries span
/// at most `max_move = √2 · max_cost` above the current distance.
///
/// The bucket count is rounded up to a power of two so the cyclic index is a mask, not an
/// integer division (one per push and per pop: ~10 % of the search time on 500² grids).
pub(crate) struct BucketQueue {
    inv_delta: f64,
    buckets: Vec<Vec<(u64, u32)>>,
    /// `buckets.len() − 1`; the length is a power of two.
    mask: usize,
    /// Absolute index of the bucket being drained.
    current: usize,
    len: usize,
}

impl BucketQueue {
    /// `None` when the cost range needs more than [`MAX_BUCKETS`] buckets.
    fn for_costs(min_cost: f64, max_cost: f64) -> Option<Self> {
        let delta = 0.5 * min_cost;
        let span = (DIAGONAL * max_cost / delta).ceil() + 2.0;
        if !(delta > 0.0 && span.is_finite() && span <= MAX_BUCKETS as f64) {
            return None;
        }
        // MAX_BUCKETS is a power of two, so rounding up stays within it.
        let count = (span as usize).next_power_of_two();
        Some(Self {
            inv_delta: 1.0 / delta,
            buckets: (0..count).map(|_| Vec::new()).collect(),
            mask: count - 1,
            current: 0,
            len: 0,
        })
    }
}

impl Queue for BucketQueue {
    #[inline(always)]
    fn push(&mut self, key: u64, value: u32) {
        let abs = (f64::from_bits(key) * self.inv_delta) as usize;
        self.buckets[abs & self.mask].push((key, value));
        self.len += 1;
    }
    #[inline(always)]
    fn pop(&mut self) -> Option<(u64, u32)> {
        if self.len == 0 {
            return None;
        }
        loop {
            if let Some(e) = self.buckets[self.current & self.mask].pop() {
                self.len -= 1;
                return Some(e);
            }
            self.current += 1;
        }
    }
}

/// Accumulated cost of a given cell path under the same move-cost rule; checks that
/// consecutive cells are distinct 8-neighbours inside the grid. A one-cell path costs 0.
pub fn path_cost(cost: &Grid<f64>, cells: &[Cell]) -> Result<f64, PlanError> {
    check_len(cost.width, cost.height, cost.data.len())?;
    let Some(&first) = cells.first() else {
        return Err(PlanError::EmptyPath);
    };
    let mut prev_cost = *cost.at(first).ok_or(PlanError::OutOfGrid {
        what: "path",
        cell: first,
        width: cost.width,
        height: cost.height,
    })?;
    let mut total = 0.0;
    for (k, pair) in cells.windows(2).enumerate() {
        let (a, b) = (pair[0], pair[1]);
        let cb = *cost.at(b).ok_or(PlanError::OutOfGrid {
            what: "path",
            cell: b,
            width: cost.width,
            height: cost.height,
        })?;
        let len = step_length(a, b).ok_or(PlanError::NotAdjacent {
            index: k + 1,
            from: a,
            to: b,
        })?;
        total += (prev_cost + cb) * 0.5 * len;
        prev_cost = cb;
    }
    Ok(total)
}

/// Length of the move `a → b` (1 or √2), `None` when they are not distinct 8-neighbours.
pub fn step_length(a: Cell, b: Cell) -> Option<f64> {
    let dx = a.x.abs_diff(b.x);
    let dy = a.y.abs_diff(b.y);
    match (dx, dy) {
        (1, 0) | (0, 1) => Some(1.0),
        (1, 1) => Some(DIAGONAL),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::test_util::below;
    use crate::rng::SplitMix64;

    /// Bellman–Ford over the same graph: relax every move until nothing changes.
    fn bellman_ford(cost: &Grid<f64>, start: Cell) -> Vec<f64> {
        let (w, h) = (cost.width, cost.height);
        let mut dist = vec![f64::INFINITY; w * h];
        dist[start.y * w + start.x] = 0.0;
        loop {
            let mut changed = false;
            for y in 0..h {
                for x in 0..w {
                    let i = y * w + x;
                    if !dist[i].is_finite() || cost.data[i].is_infinite() {
                        continue;
                    }
                    for &(dx, dy, len) in &NEIGHBOURS {
                        let (nx, ny) = (x as isize + dx, y as isize + dy);
                        if nx < 0 || ny < 0 || nx >= w as isize || ny >= h as isize {
                            continue;
                        }
                        let j = ny as usize * w + nx as usize;
                        if cost.data[j].is_infinite() {
                            continue;
                        }
                        let nd = dist[i] + (cost.data[i] + cost.data[j]) / 2.0 * len;
                        if nd < dist[j] {
                            dist[j] = nd;
                            changed = true;
                        }
                    }
                }
            }
            if !changed {
                return dist;
            }
        }
    }

    fn random_grid(rng: &mut SplitMix64, w: usize, h: usize, p_forbidden: f64) -> Grid<f64> {
        let data = (0..w * h)
            .map(|_| {
                if rng.next_f64() < p_forbidden {
                    f64::INFINITY
                } else {
                    0.1 + 10.0 * rng.next_f64()
                }
            })
            .collect();
        Grid::new(w, h, data).unwrap()
    }

    /// Relative tolerance of 1e-9: both sides sum the same ≤ ~400 terms in f64 (error
    /// ~1e-14 relative); only the summation order differs.
    const REL_TOL: f64 = 1e-9;

    fn check_path(grid: &Grid<f64>, start: Cell, goal: Cell, r: &PathResult) {
        assert_eq!(r.cells.first(), Some(&start));
        assert_eq!(r.cells.last(), Some(&goal));
        for p in &r.cells {
            assert!(
                grid.at(*p).unwrap().is_finite(),
                "forbidden cell {p} on path"
            );
        }
        let recomputed = path_cost(grid, &r.cells).unwrap();
        assert!(
            (recomputed - r.cost).abs() <= REL_TOL * r.cost.max(1.0),
            "recomputed {recomputed} vs reported {}",
            r.cost
        );
    }

    #[test]
    fn matches_bellman_ford_on_random_grids() {
        let mut rng = SplitMix64::new(42);
        let mut compared = 0;
        for trial in 0..60 {
            let w = 1 + below(&mut rng, 14);
            let h = 1 + below(&mut rng, 14);
            let p = [0.0, 0.15, 0.3][trial % 3];
            let grid = random_grid(&mut rng, w, h, p);
            let start = Cell::new(below(&mut rng, w), below(&mut rng, h));
            let goal = Cell::new(below(&mut rng, w), below(&mut rng, h));
            let reference = bellman_ford(&grid, start);
            let want = reference[goal.y * w + goal.x];
            match shortest_path(&grid, start, goal) {
                Ok(r) => {
                    assert!(
                        (r.cost - want).abs() <= REL_TOL * want.max(1.0),
                        "trial {trial}: dijkstra {} vs bellman-ford {want}",
                        r.cost
                    );
                    check_path(&grid, start, goal, &r);
                    compared += 1;
                }
                Err(PlanError::ForbiddenEndpoint { .. }) => {
                    assert!(
                        grid.at(start).unwrap().is_infinite()
                            || grid.at(goal).unwrap().is_infinite()
                    );
                }
                Err(PlanError::Unreachable { .. }) => assert!(want.is_infinite()),
                Err(e) => panic!("trial {trial}: unexpected error {e}"),
            }
        }
        assert!(compared > 30, "only {compared} trials compared");
    }

    /// The bucket queue must give bit-identical distances to the binary heap (the argument in
    /// `BucketQueue`'s docs), including on cost ranges near its limit; a too-wide range must
    /// fall back to the heap.
    #[test]
    fn bucket_queue_equals_binary_heap() {
        let mut rng = SplitMix64::new(77);
        for (trial, &(lo, hi)) in [(0.1, 10.0), (1.0, 1.0), (1e-3, 8.0), (0.5, 3000.0)]
            .iter()
            .cycle()
            .take(40)
            .enumerate()
        {
            let (w, h) = (5 + below(&mut rng, 40), 5 + below(&mut rng, 40));
            let data = (0..w * h)
                .map(|_| {
                    if rng.next_f64() < 0.1 {
                        f64::INFINITY
                    } else {
                        lo + (hi - lo) * rng.next_f64()
                    }
                })
                .collect();
            let mut grid = Grid::new(w, h, data).unwrap();
            let (s, g) = (Cell::new(0, 0), Cell::new(w - 1, h - 1));
            grid.data[0] = lo;
            grid.data[w * h - 1] = hi;
            let (min_c, max_c) = finite_cost_range(&grid);
            let Some(q) = BucketQueue::for_costs(min_c, max_c) else {
                panic!("trial {trial}: range [{min_c}, {max_c}] should fit the bucket queue");
            };
            let a = shortest_path_with(&grid, s, g, q);
            let b = shortest_path_with(&grid, s, g, StdBinaryHeap::new());
            match (a, b) {
                (Ok(a), Ok(b)) => {
                    assert_eq!(a.cost.to_bits(), b.cost.to_bits(), "trial {trial}");
                    check_path(&grid, s, g, &a);
                }
                (Err(PlanError::Unreachable { .. }), Err(PlanError::Unreachable { .. })) => {}
                (a, b) => panic!("trial {trial}: bucket {a:?} vs heap {b:?}"),
            }
        }
        assert!(BucketQueue::for_costs(1e-6, 1e6).is_none());
        // And the public entry point still works on such a range (heap fallback).
        let g = Grid::new(3, 1, vec![1e-6, 1e6, 1e-6]).unwrap();
        let r = shortest_path(&g, Cell::new(0, 0), Cell::new(2, 0)).unwrap();
        assert!((r.cost - (1e6 + 1e-6)).abs() <= 1e-9 * r.cost);
    }

    #[test]
    fn hand_computed_costs() {
        // Same grid as checked against scikit-image by hand:
        // [[2, 3, 5], [1, 1, 1]], start (0,0) → goal (2,0) via (1,1), (2,1):
        // (2+1)/2·√2 + (1+1)/2 + (1+5)/2 = 4 + 1.5·√2 = 6.1213203… (skimage: 6.12132034)
        let g = Grid::new(3, 2, vec![2.0, 3.0, 5.0, 1.0, 1.0, 1.0]).unwrap();
        let r = shortest_path(&g, Cell::new(0, 0), Cell::new(2, 0)).unwrap();
        assert!(
            (r.cost - (4.0 + 1.5 * DIAGONAL)).abs() < 1e-12,
            "{}",
            r.cost
        );
        let r = shortest_path(&g, Cell::new(0, 0), Cell::new(0, 0)).unwrap();
        assert_eq!(r.cost, 0.0);
        assert_eq!(r.cells, vec![Cell::new(0, 0)]);
    }

    #[test]
    fn path_goes_around_a_wall() {
        let (w, h) = (9, 7);
        let mut data = vec![1.0; w * h];
        for y in 0..h - 1 {
            data[y * w + 4] = f64::INFINITY;
        }
        let g = Grid::new(w, h, data).unwrap();
        let r = shortest_path(&g, Cell::new(0, 0), Cell::new(8, 0)).unwrap();
        check_path(&g, Cell::new(0, 0), Cell::new(8, 0), &r);
        assert!(r.cells.contains(&Cell::new(4, 6)));
    }

    #[test]
    fn error_cases() {
        let ok = Grid::new(3, 3, vec![1.0; 9]).unwrap();
        let c00 = Cell::new(0, 0);
        assert!(matches!(
            shortest_path(&ok, Cell::new(3, 0), c00),
            Err(PlanError::OutOfGrid { what: "start", .. })
        ));
        assert!(matches!(
            shortest_path(&ok, c00, Cell::new(0, 5)),
            Err(PlanError::OutOfGrid { what: "goal", .. })
        ));
        for bad in [f64::NAN, 0.0, -2.0] {
            let mut d = vec![1.0; 9];
            d[5] = bad;
            d[7] = bad;
            let g = Grid::new(3, 3, d).unwrap();
            match shortest_path(&g, c00, Cell::new(2, 2)) {
                Err(PlanError::InvalidCost { cell, .. }) => assert_eq!(cell, Cell::new(2, 1)),
                other => panic!("cost {bad}: expected InvalidCost, got {other:?}"),
            }
        }
        let mut d = vec![1.0; 9];
        d[8] = f64::INFINITY;
        let g = Grid::new(3, 3, d.clone()).unwrap();
        assert!(matches!(
            shortest_path(&g, c00, Cell::new(2, 2)),
            Err(PlanError::ForbiddenEndpoint { what: "goal", .. })
        ));
        assert!(matches!(
            shortest_path(&g, Cell::new(2, 2), c00),
            Err(PlanError::ForbiddenEndpoint { what: "start", .. })
        ));
        // Wall of forbidden cells down the middle column.
        let d = [1.0, f64::INFINITY, 1.0].repeat(3);
        let g = Grid::new(3, 3, d).unwrap();
        assert!(matches!(
            shortest_path(&g, c00, Cell::new(2, 2)),
            Err(PlanError::Unreachable { .. })
        ));
        let empty = Grid::new(0, 0, Vec::new()).unwrap();
        assert!(matches!(
            shortest_path(&empty, c00, c00),
            Err(PlanError::EmptyGrid { .. })
        ));
        let bad_len = Grid {
            width: 2,
            height: 2,
            data: vec![1.0; 3],
        };
        assert!(matches!(
            shortest_path(&bad_len, c00, c00),
            Err(PlanError::DimensionMismatch { .. })
        ));
    }

    #[test]
    fn path_cost_rejects_gaps() {
        let g = Grid::new(3, 3, vec![1.0; 9]).unwrap();
        let err = path_cost(&g, &[Cell::new(0, 0), Cell::new(2, 0)]);
        assert!(matches!(err, Err(PlanError::NotAdjacent { index: 1, .. })));
        assert!(matches!(path_cost(&g, &[]), Err(PlanError::EmptyPath)));
    }
}
