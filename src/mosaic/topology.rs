//! Topology inference: from the current frame-to-mosaic estimates, which non-consecutive
//! frames overlap?
//!
//! Each frame's footprint is its image rectangle mapped into the mosaic (a convex
//! quadrilateral for any homography that keeps the frame in front of the camera). The overlap
//! of two frames is the area of the intersection of their footprints (Sutherland–Hodgman
//! clipping of one convex polygon by the other, shoelace area) over the smaller footprint's
//! area: 1 when one frame lies inside the other.
//!
//! [`RoundSchedule`] orders a round's work: which candidates are kept is decided in overlap
//! order, what is registered is done ahead of that, in frame order.
//!
//! [`contradicted_bridge`] checks the result: a group of frames the map holds by one link
//! alone, where the overlaps the map predicts across that link did not register, hangs on a
//! false registration and is cut off rather than drawn in the wrong place.

use nalgebra::Point2;

use crate::geometry::{Homography, image_corners, transfer};

/// The footprint of a `width × height` frame in the mosaic, `None` if a corner does not map.
pub fn footprint(h: &Homography, width: f64, height: f64) -> Option<Vec<Point2<f64>>> {
    image_corners(width, height)
        .iter()
        .map(|c| transfer(h, c))
        .collect::<Option<Vec<_>>>()
}

/// Signed area (shoelace): positive for counter-clockwise in x-right/y-up terms.
pub fn signed_area(poly: &[Point2<f64>]) -> f64 {
    let n = poly.len();
    (0..n)
        .map(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            a.x * b.y - b.x * a.y
        })
        .sum::<f64>()
        / 2.0
}

/// Intersection of two convex polygons (Sutherland–Hodgman; the clip polygon's orientation is
/// normalised first).
pub fn clip(subject: &[Point2<f64>], clip: &[Point2<f64>]) -> Vec<Point2<f64>> {
    let mut clip_poly = clip.to_vec();
    if signed_area(&clip_poly) < 0.0 {
        clip_poly.reverse();
    }
    let inside = |p: &Point2<f64>, a: &Point2<f64>, b: &Point2<f64>| {
        (b.x - a.x) * (p.y - a.y) - (b.y - a.y) * (p.x - a.x) >= 0.0
    };
    let intersect = |p: &Point2<f64>, q: &Point2<f64>, a: &Point2<f64>, b: &Point2<f64>| {
        let (d1, d2) = (q - p, b - a);
        let den = d1.x * d2.y - d1.y * d2.x;
        if den.abs() < 1e-12 {
            return *p;
        }
        let t = ((a.x - p.x) * d2.y - (a.y - p.y) * d2.x) / den;
        p + d1 * t
    };
    let mut out = subject.to_vec();
    for i in 0..clip_poly.len() {
        if out.is_empty() {
            break;
        }
        let (a, b) = (clip_poly[i], clip_poly[(i + 1) % clip_poly.len()]);
        let input = std::mem::take(&mut out);
        for j in 0..input.len() {
            let (p, q) = (input[j], input[(j + 1) % input.len()]);
            match (inside(&p, &a, &b), inside(&q, &a, &b)) {
                (true, true) => out.push(q),
                (true, false) => out.push(intersect(&p, &q, &a, &b)),
                (false, true) => {
                    out.push(intersect(&p, &q, &a, &b));
                    out.push(q);
                }
                (false, false) => {}
            }
        }
    }
    out
}

/// Overlap of two footprints as a fraction of the smaller one, in [0, 1].
pub fn overlap_fraction(a: &[Point2<f64>], b: &[Point2<f64>]) -> f64 {
    let (aa, ab) = (signed_area(a).abs(), signed_area(b).abs());
    let smaller = aa.min(ab);
    if smaller <= 0.0 {
        return 0.0;
    }
    let inter = clip(a, b);
    if inter.len() < 3 {
        return 0.0;
    }
    (signed_area(&inter).abs() / smaller).clamp(0.0, 1.0)
}

/// Non-consecutive pairs (i < j, j − i > 1) whose predicted overlap is at least `min_overlap`,
/// largest overlap first, skipping those in `known`.
pub fn predicted_pairs(
    footprints: &[Option<Vec<Point2<f64>>>],
    min_overlap: f64,
    known: &std::collections::HashSet<(usize, usize)>,
) -> Vec<(usize, usize, f64)> {
    let mut out = Vec::new();
    for i in 0..footprints.len() {
        let Some(fi) = &footprints[i] else { continue };
        for (j, fj) in footprints.iter().enumerate().skip(i + 2) {
            if known.contains(&(i, j)) {
                continue;
            }
            let Some(fj) = fj else { continue };
            let o = overlap_fraction(fi, fj);
            if o >= min_overlap {
                out.push((i, j, o));
            }
        }
    }
    out.sort_by(|a, b| b.2.total_cmp(&a.2).then((a.0, a.1).cmp(&(b.0, b.1))));
    out
}

/// What became of a candidate pair of a [`RoundSchedule`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Outcome {
    Unregistered,
    Succeeded,
    Failed,
}

/// What a topology round does next, as told by [`RoundSchedule::step`].
#[derive(Debug, PartialEq, Eq)]
pub enum RoundStep {
    /// Register these candidates (indices into the round's list, in frame order) and
    /// [`record`](RoundSchedule::record) each outcome before asking again.
    Register(Vec<usize>),
    /// The round takes candidate `index`: it was registered, `succeeded` or not. A pair that
    /// succeeded is kept; its frames have one free partner slot fewer.
    Take {
        /// The candidate's index in the round's list.
        index: usize,
        /// Whether it registered (and so is kept).
        succeeded: bool,
    },
    /// Every candidate is decided.
    Done,
}

/// The order of work of one topology round.
///
/// Which pairs a round keeps is decided largest predicted overlap first: a candidate is taken
/// while both its frames have a free partner slot (`max_partners`), and one that fails to
/// register frees those slots for the next. Registering in that order, though, jumps about the
/// whole survey, and once a dive outgrows the prepared-frame cache nearly every pair re-reads
/// both its frames from disk: at 2,000 frames that made time per frame grow with the dive.
///
/// So pairs are registered ahead of the decision, in batches in frame order. A batch is the
/// pairs the decision would take if every unregistered one succeeded; the decision then
/// replays in overlap order over the outcomes, and asks for another batch only when a failure
/// freed a slot for a pair nobody registered yet. The pairs kept are exactly those of
/// registering one by one in overlap order (registration is deterministic); what a batch may
/// waste is a pair that a freed slot's new partner then crowds out, which is rare.
///
/// A frame's failures are bounded per round ([`RoundSchedule::with_failure_budget`]): the
/// candidates it has left wait for the next round's estimate instead of failing in turn,
/// each one a scattered registration of its own batch.
pub struct RoundSchedule {
    pairs: Vec<(usize, usize)>,
    outcome: Vec<Outcome>,
    degree: Vec<usize>,
    max_partners: usize,
    batch_cap: usize,
    /// Failed registrations this round, per frame, and how many a frame may have before its
    /// remaining candidates wait for the next round.
    failures: Vec<usize>,
    max_failures: usize,
    next: usize,
}

impl RoundSchedule {
    /// `pairs` in decision order (largest overlap first); `degree[k]` is frame `k`'s partners
    /// already; a batch holds at most `batch_cap` pairs (it bounds the registrations held
    /// before they are decided).
    pub fn new(
        pairs: Vec<(usize, usize)>,
        degree: Vec<usize>,
        max_partners: usize,
        batch_cap: usize,
    ) -> Self {
        let n = pairs.len();
        Self {
            pairs,
            outcome: vec![Outcome::Unregistered; n],
            failures: vec![0; degree.len()],
            max_failures: usize::MAX,
            degree,
            max_partners,
            batch_cap: batch_cap.max(1),
            next: 0,
        }
    }

    /// A frame whose registrations failed `max_failures` times this round has its remaining
    /// candidates left to the next round: they are neither registered nor taken. A pair fails
    /// mostly because the estimate that predicted it is off there (a chain that drifted
    /// between two lanes): its frame's next candidates come from the same estimate and fail
    /// the same way, each a registration, until global alignment has corrected it.
    pub fn with_failure_budget(mut self, max_failures: usize) -> Self {
        self.max_failures = max_failures.max(1);
        self
    }

    /// The candidate pair at `index`.
    pub fn pair(&self, index: usize) -> (usize, usize) {
        self.pairs[index]
    }

    /// How many candidates the decision has passed (for progress).
    pub fn decided(&self) -> usize {
        self.next
    }

    /// Whether both frames of `(i, j)` still have a free partner slot and failures to spare.
    fn admissible(&self, degree: &[usize], failures: &[usize], (i, j): (usize, usize)) -> bool {
        let open = |k: usize| degree[k] < self.max_partners && failures[k] < self.max_failures;
        open(i) && open(j)
    }

    /// Records whether a candidate of the last batch registered.
    pub fn record(&mut self, index: usize, succeeded: bool) {
        self.outcome[index] = if succeeded {
            Outcome::Succeeded
        } else {
            Outcome::Failed
        };
    }

    /// Advances the decision: the next pair taken, or the batch to register first.
    pub fn step(&mut self) -> RoundStep {
        while self.next < self.pairs.len() {
            let index = self.next;
            let pair = self.pairs[index];
            if !self.admissible(&self.degree, &self.failures, pair) {
                self.next += 1;
                continue;
            }
            if self.outcome[index] == Outcome::Unregistered {
                return RoundStep::Register(self.batch());
            }
            let succeeded = self.outcome[index] == Outcome::Succeeded;
            let count = if succeeded {
                &mut self.degree
            } else {
                &mut self.failures
            };
            count[pair.0] += 1;
            count[pair.1] += 1;
            self.next += 1;
            return RoundStep::Take { index, succeeded };
        }
        RoundStep::Done
    }

    /// The unregistered pairs the decision would take from here on if each succeeded, in
    /// frame order; never empty when called on an unregistered candidate with room.
    fn batch(&self) -> Vec<usize> {
        let mut degree = self.degree.clone();
        let mut failures = self.failures.clone();
        let mut batch = Vec::new();
        for index in self.next..self.pairs.len() {
            let (i, j) = self.pairs[index];
            if !self.admissible(&degree, &failures, (i, j)) {
                continue;
            }
            match self.outcome[index] {
                Outcome::Failed => {
                    failures[i] += 1;
                    failures[j] += 1;
                    continue;
                }
                Outcome::Succeeded => {}
                Outcome::Unregistered => batch.push(index),
            }
            degree[i] += 1;
            degree[j] += 1;
            if batch.len() == self.batch_cap {
                break;
            }
        }
        let pairs = &self.pairs;
        batch.sort_by_key(|&index| {
            let (i, j) = pairs[index];
            (i.min(j), i.max(j))
        });
        batch
    }
}

/// A link that a group of frames hangs on alone (a bridge of the pair graph), which the
/// map's own predictions contradict ([`contradicted_bridge`]).
#[derive(Clone, Debug, PartialEq)]
pub struct ContradictedBridge {
    /// The link, as given.
    pub link: (usize, usize),
    /// The frames on its far side from the reference, ascending.
    pub side: Vec<usize>,
    /// Pairs across it that the map predicted to overlap and that did not register.
    pub failed_across: usize,
}

/// Failed predicted overlaps across a bridge that contradict it: at least this many, and at
/// least [`CONTRADICTED_PER_FRAME`] per frame on its far side. Measured on 29 simulated
/// lawnmowers (dark, lamp-lit, tilted 25–35°, algae still and swaying): in the right maps a
/// bridge had at most 3 failed overlaps across it (a 2-frame side on a low-texture floor),
/// in the wrong ones 8 to 108 (a turn's false link: 29 across a 4-frame side).
pub const CONTRADICTED_MIN_FAILED: usize = 8;

/// See [`CONTRADICTED_MIN_FAILED`].
pub const CONTRADICTED_PER_FRAME: usize = 2;

/// Among `links` (verified pairs of frames; any order, repeats allowed) restricted to the
/// frames in `members`, the bridge whose far side from `reference` is crossed by the most
/// `failed` predicted overlaps, if that many contradict it ([`CONTRADICTED_MIN_FAILED`],
/// [`CONTRADICTED_PER_FRAME`]). A right link that a group hangs on alone can have a failed
/// overlap or two across it (little texture, a turn seen in another perspective); a false
/// one places its group where nothing it is predicted to overlap agrees with it.
pub fn contradicted_bridge(
    members: &[usize],
    links: &[(usize, usize)],
    failed: &[(usize, usize)],
    reference: usize,
) -> Option<ContradictedBridge> {
    let index: std::collections::HashMap<usize, usize> =
        members.iter().enumerate().map(|(k, &f)| (f, k)).collect();
    let n = members.len();
    let root = *index.get(&reference)?;
    let mut adjacency: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n];
    for (e, &(a, b)) in links.iter().enumerate() {
        if let (Some(&u), Some(&v)) = (index.get(&a), index.get(&b))
            && u != v
        {
            adjacency[u].push((v, e));
            adjacency[v].push((u, e));
        }
    }
    // Depth-first from the reference (iterative: a chain of thousands of frames is that
    // deep): entry times, subtree exits and low-links (Tarjan's bridges). A tree edge
    // parent → v is a bridge when nothing in v's subtree reaches above v by another link;
    // v's subtree is then the far side.
    const UNSEEN: usize = usize::MAX;
    let (mut tin, mut tout, mut low) = (vec![UNSEEN; n], vec![0; n], vec![0; n]);
    let mut tree_edge = vec![(UNSEEN, UNSEEN); n]; // (parent, link index)
    let mut clock = 0;
    let mut stack = vec![(root, 0usize)];
    tin[root] = clock;
    low[root] = clock;
    while let Some(&mut (u, ref mut next)) = stack.last_mut() {
        if let Some(&(v, e)) = adjacency[u].get(*next) {
            *next += 1;
            if e == tree_edge[u].1 {
                continue;
            }
            if tin[v] == UNSEEN {
                clock += 1;
                tin[v] = clock;
                low[v] = clock;
                tree_edge[v] = (u, e);
                stack.push((v, 0));
            } else {
                low[u] = low[u].min(tin[v]);
            }
        } else {
            stack.pop();
            tout[u] = clock;
            let (parent, _) = tree_edge[u];
            if parent != UNSEEN {
                low[parent] = low[parent].min(low[u]);
            }
        }
    }
    let inside = |v: usize, x: usize| tin[x] != UNSEEN && tin[v] <= tin[x] && tin[x] <= tout[v];
    let failed: Vec<(usize, usize)> = failed
        .iter()
        .filter_map(|(a, b)| Some((*index.get(a)?, *index.get(b)?)))
        .collect();
    (0..n)
        .filter(|&v| tree_edge[v].0 != UNSEEN && low[v] > tin[tree_edge[v].0])
        .filter_map(|v| {
            let across = failed
                .iter()
                .filter(|&&(a, b)| inside(v, a) != inside(v, b))
                .count();
            let side: Vec<usize> = (0..n)
                .filter(|&x| inside(v, x))
                .map(|x| members[x])
                .collect();
            let needed = CONTRADICTED_MIN_FAILED.max(CONTRADICTED_PER_FRAME * side.len());
            (across >= needed).then(|| ContradictedBridge {
                link: links[tree_edge[v].1],
                side: {
                    let mut s = side;
                    s.sort_unstable();
                    s
                },
                failed_across: across,
            })
        })
        .max_by_key(|b| (b.failed_across, std::cmp::Reverse(b.side.len())))
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::rng::SplitMix64;

    /// Registering one by one in decision order: the pairs kept.
    fn one_by_one(
        pairs: &[(usize, usize)],
        mut degree: Vec<usize>,
        (max_partners, max_failures): (usize, usize),
        succeeds: &dyn Fn(usize) -> bool,
    ) -> Vec<usize> {
        let mut kept = Vec::new();
        let mut failures = vec![0; degree.len()];
        for (index, &(i, j)) in pairs.iter().enumerate() {
            if degree[i] >= max_partners || degree[j] >= max_partners {
                continue;
            }
            if failures[i] >= max_failures || failures[j] >= max_failures {
                continue;
            }
            if succeeds(index) {
                degree[i] += 1;
                degree[j] += 1;
                kept.push(index);
            } else {
                failures[i] += 1;
                failures[j] += 1;
            }
        }
        kept
    }

    /// Runs a schedule to the end: the pairs kept, the pairs taken (registered and decided),
    /// and every batch of registrations in the order made.
    fn scheduled(
        pairs: &[(usize, usize)],
        degree: Vec<usize>,
        (max_partners, max_failures): (usize, usize),
        batch_cap: usize,
        succeeds: &dyn Fn(usize) -> bool,
    ) -> (Vec<usize>, usize, Vec<Vec<usize>>) {
        let mut schedule = RoundSchedule::new(pairs.to_vec(), degree, max_partners, batch_cap)
            .with_failure_budget(max_failures);
        let (mut kept, mut taken, mut batches) = (Vec::new(), 0, Vec::new());
        loop {
            match schedule.step() {
                RoundStep::Register(batch) => {
                    for &index in &batch {
                        schedule.record(index, succeeds(index));
                    }
                    batches.push(batch);
                }
                RoundStep::Take { index, succeeded } => {
                    assert_eq!(succeeded, succeeds(index));
                    taken += 1;
                    if succeeded {
                        kept.push(index);
                    }
                }
                RoundStep::Done => break,
            }
        }
        (kept, taken, batches)
    }

    #[test]
    fn a_schedule_keeps_exactly_the_pairs_of_registering_one_by_one() {
        let mut rng = SplitMix64::new(7);
        let (mut registrations, mut taken_total) = (0, 0);
        for case in 0..400 {
            let frames = 5 + (rng.next_u64() % 60) as usize;
            let count = (rng.next_u64() % 300) as usize;
            let pairs: Vec<(usize, usize)> = (0..count)
                .map(|_| {
                    let i = (rng.next_u64() % frames as u64) as usize;
                    let j = (i + 2 + (rng.next_u64() % 6) as usize) % frames;
                    (i.min(j), i.max(j))
                })
                .filter(|&(i, j)| i != j)
                .collect();
            let degree: Vec<usize> = (0..frames).map(|_| (rng.next_u64() % 3) as usize).collect();
            // From none failing to 3 in 4 failing.
            let (fail_seed, fail_in_4) = (rng.next_u64(), rng.next_u64() % 4);
            let succeeds = move |index: usize| {
                SplitMix64::new(fail_seed ^ index as u64).next_u64() % 4 >= fail_in_4
            };
            let cap = [1, 3, 16, 4096][case % 4];
            let limits = (4, [usize::MAX, 1, 3][(case / 4) % 3]);
            let want = one_by_one(&pairs, degree.clone(), limits, &succeeds);
            let (kept, taken, batches) = scheduled(&pairs, degree, limits, cap, &succeeds);
            assert_eq!(kept, want, "case {case}");
            let mut registered: Vec<usize> = batches.iter().flatten().copied().collect();
            let made = registered.len();
            registered.sort_unstable();
            registered.dedup();
            assert_eq!(
                registered.len(),
                made,
                "case {case}: a pair registered twice"
            );
            for batch in &batches {
                assert!(!batch.is_empty() && batch.len() <= cap, "case {case}");
                assert!(
                    batch.windows(2).all(|w| pairs[w[0]] <= pairs[w[1]]),
                    "case {case}: a batch out of frame order"
                );
            }
            if limits.1 != usize::MAX {
                continue;
            }
            if fail_in_4 == 0 {
                assert_eq!(made, taken, "case {case}: nothing fails, nothing is wasted");
            }
            registrations += made;
            taken_total += taken;
        }
        let wasted = registrations - taken_total;
        eprintln!("{wasted} of {registrations} registrations not taken");
        assert!(taken_total > 1000);
        assert!(
            wasted * 10 < registrations,
            "{wasted} of {registrations} wasted"
        );
    }

    /// A failed pair frees its frames' slots for the next candidate, which no batch took yet.
    #[test]
    fn a_failure_frees_a_slot_for_the_next_candidate() {
        // Frame 0 has room for one partner; (0, 2) fails, so (0, 3) is taken instead and
        // (0, 4) is not.
        let pairs = vec![(0, 2), (0, 3), (0, 4), (5, 7)];
        let succeeds = |index: usize| index != 0;
        let degree = vec![3, 0, 0, 0, 0, 0, 0, 0];
        let (kept, taken, batches) =
            scheduled(&pairs, degree.clone(), (4, usize::MAX), 64, &succeeds);
        assert_eq!(kept, vec![1, 3]);
        assert_eq!(taken, 3);
        // First the pairs that would be taken if all succeeded, in frame order; then the one
        // the failure let in.
        assert_eq!(batches, vec![vec![0, 3], vec![1]]);
        // With a budget of one failure per frame, frame 0's next candidates wait for the
        // next round: only (5, 7) is kept, and (0, 3) is never registered.
        let (kept, taken, batches) = scheduled(&pairs, degree, (4, 1), 64, &succeeds);
        assert_eq!((kept, taken), (vec![3], 2));
        assert_eq!(batches, vec![vec![0, 3]]);
    }

    fn square(x: f64, y: f64, s: f64) -> Vec<Point2<f64>> {
        vec![
            Point2::new(x, y),
            Point2::new(x + s, y),
            Point2::new(x + s, y + s),
            Point2::new(x, y + s),
        ]
    }

    #[test]
    fn overlap_of_shifted_squares() {
        // Half-shifted squares of side 10 share 50 of 100 units.
        let o = overlap_fraction(&square(0.0, 0.0, 10.0), &square(5.0, 0.0, 10.0));
        assert!((o - 0.5).abs() < 1e-12, "{o}");
        assert_eq!(
            overlap_fraction(&square(0.0, 0.0, 10.0), &square(20.0, 0.0, 10.0)),
            0.0
        );
        // Nested: the small one lies wholly inside.
        let o = overlap_fraction(&square(0.0, 0.0, 10.0), &square(2.0, 2.0, 3.0));
        assert!((o - 1.0).abs() < 1e-12, "{o}");
    }

    #[test]
    fn orientation_does_not_matter() {
        let mut b = square(5.0, 5.0, 10.0);
        b.reverse();
        let o = overlap_fraction(&square(0.0, 0.0, 10.0), &b);
        assert!((o - 0.25).abs() < 1e-12, "{o}");
    }

    /// Frames 0–3 hold each other by a loop; 4 and 5 hang on the link 3–4 alone.
    fn loop_and_tail() -> (Vec<usize>, Vec<(usize, usize)>) {
        let members = (0..6).collect();
        let links = vec![(0, 1), (1, 2), (2, 3), (3, 0), (3, 4), (4, 5)];
        (members, links)
    }

    /// 8 failed overlaps across the link 3–4 of [`loop_and_tail`] (the tail placed where
    /// nothing agrees with it).
    const ACROSS_THE_TAIL: [(usize, usize); 8] = [
        (4, 0),
        (4, 1),
        (4, 2),
        (5, 0),
        (5, 1),
        (5, 2),
        (0, 4),
        (5, 3),
    ];

    #[test]
    fn a_bridge_whose_predicted_overlaps_failed_is_found_with_its_far_side() {
        let (members, links) = loop_and_tail();
        // And some within either side, which say nothing about the link.
        let failed = [&ACROSS_THE_TAIL[..], &[(0, 2), (1, 3)]].concat();
        let b = contradicted_bridge(&members, &links, &failed, 0).expect("contradicted");
        assert_eq!(b.link, (3, 4));
        assert_eq!(b.side, vec![4, 5]);
        assert_eq!(b.failed_across, 8);
        // From the tail's side the far side is the loop (4 frames: 8 is still enough).
        let b = contradicted_bridge(&members, &links, &failed, 5).expect("contradicted");
        assert_eq!(b.side, vec![0, 1, 2, 3]);
    }

    #[test]
    fn a_bridge_with_a_few_failed_overlaps_and_a_loop_with_many_are_kept() {
        let (members, links) = loop_and_tail();
        let few = [(4, 0), (5, 1), (4, 2)];
        assert_eq!(contradicted_bridge(&members, &links, &few, 0), None);
        // Failures between frames that other links hold together contradict no bridge.
        let within = [[(0, 2), (1, 3)].repeat(4), vec![(2, 0)]].concat();
        assert_eq!(contradicted_bridge(&members, &links, &within, 0), None);
        // Closing the tail into the loop: no bridge is left to contradict.
        let mut closed = links.clone();
        closed.push((5, 2));
        assert_eq!(
            contradicted_bridge(&members, &closed, &ACROSS_THE_TAIL, 0),
            None
        );
    }
}
