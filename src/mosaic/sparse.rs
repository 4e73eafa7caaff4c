//! Direct solution of the block-sparse normal equations of [`super::lm`] (the solver of
//! [`super::align`] and [`super::pose`]): reverse Cuthill–McKee ordering of the frame graph,
//! then an envelope (skyline) Cholesky factorisation.
//!
//! Why: a survey's frame graph is a long chain with cross-links (lawnmower legs, loops), so
//! after RCM its matrix is banded with a bandwidth of about one leg, and a banded factorisation
//! is exact in one pass where conjugate gradients need hundreds of iterations on a 2,000-frame
//! chain (its condition number grows with the chain's length) and LM then crawls. Storage is
//! the envelope — frames × (leg length × block size) — which for a survey grows linearly with
//! the frames as the pairs do; when an unusual graph (everything overlapping everything) would
//! make the envelope larger than `max_entries`, the caller falls back to PCG, whose memory is
//! the pair blocks themselves.

use std::collections::VecDeque;

use nalgebra::DVector;

use super::lm::Normal;

/// Reverse Cuthill–McKee order of the block graph (nodes = frames, edges = pair blocks),
/// component by component, each started from a node of least degree.
fn rcm(nodes: usize, edges: &[(usize, usize)]) -> Vec<usize> {
    let mut adj = vec![Vec::new(); nodes];
    for &(a, b) in edges {
        adj[a].push(b);
        adj[b].push(a);
    }
    for a in &mut adj {
        a.sort_unstable();
        a.dedup();
    }
    let mut seen = vec![false; nodes];
    let mut order = Vec::with_capacity(nodes);
    let mut by_degree: Vec<usize> = (0..nodes).collect();
    by_degree.sort_by_key(|&v| adj[v].len());
    for &s in &by_degree {
        if seen[s] {
            continue;
        }
        seen[s] = true;
        let mut queue = VecDeque::from([s]);
        while let Some(v) = queue.pop_front() {
            order.push(v);
            let mut next: Vec<usize> = adj[v].iter().copied().filter(|&u| !seen[u]).collect();
            next.sort_by_key(|&u| adj[u].len());
            for u in next {
                seen[u] = true;
                queue.push_back(u);
            }
        }
    }
    order.reverse();
    order
}

/// Solves `(A + λ diag A) x = rhs` for the block system `n` exactly, or `None` when the
/// envelope would exceed `max_entries` or the matrix is not positive definite.
pub(super) fn solve_direct(
    n: &Normal,
    lambda: f64,
    max_entries: usize,
) -> Option<Vec<DVector<f64>>> {
    let k = n.k;
    let m = n.diag.len();
    if m == 0 {
        return Some(Vec::new());
    }
    let edges: Vec<(usize, usize)> = n.off.iter().map(|(a, b, _)| (*a, *b)).collect();
    let order = rcm(m, &edges);
    let mut pos = vec![0usize; m];
    for (p, &v) in order.iter().enumerate() {
        pos[v] = p;
    }
    // First block column of each block row in the new order.
    let mut first_block: Vec<usize> = (0..m).collect();
    for &(a, b) in &edges {
        let (pa, pb) = (pos[a], pos[b]);
        let (lo, hi) = (pa.min(pb), pa.max(pb));
        first_block[hi] = first_block[hi].min(lo);
    }
    // Scalar envelope: row r (block p = r / k) starts at column first_block[p]·k.
    let size = m * k;
    let mut start = vec![0usize; size];
    let mut offset = vec![0usize; size + 1];
    for r in 0..size {
        start[r] = first_block[r / k] * k;
        offset[r + 1] = offset[r] + (r + 1 - start[r]);
        if offset[r + 1] > max_entries {
            return None;
        }
    }
    let mut env = vec![0.0f64; offset[size]];
    let at = |r: usize, c: usize| offset[r] + (c - start[r]);
    // Fill the lower triangle: diagonal blocks (damped) and off-diagonal blocks.
    for (v, d) in n.diag.iter().enumerate() {
        let p = pos[v];
        for i in 0..k {
            for j in 0..=i {
                let mut val = d[(i, j)];
                if i == j {
                    val += lambda * d[(i, i)] + 1e-12;
                }
                env[at(p * k + i, p * k + j)] = val;
            }
        }
    }
    for (a, b, blk) in &n.off {
        // blk = J_aᵀ W J_b: rows of a, columns of b.
        let (pa, pb) = (pos[*a], pos[*b]);
        for i in 0..k {
            for j in 0..k {
                let (r, c) = if pa > pb {
                    (pa * k + i, pb * k + j)
                } else {
                    (pb * k + j, pa * k + i)
                };
                env[at(r, c)] += blk[(i, j)];
            }
        }
    }
    // Envelope Cholesky, row by row: L[r][c] = (A[r][c] − Σ_t L[r][t] L[c][t]) / L[c][c].
    for r in 0..size {
        for c in start[r]..=r {
            let lo = start[r].max(start[c]);
            let mut s = env[at(r, c)];
            let (row_r, row_c) = (at(r, lo), at(c, lo));
            for t in 0..(c - lo) {
                s -= env[row_r + t] * env[row_c + t];
            }
            if c == r {
                if s.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) || !s.is_finite() {
                    return None;
                }
                env[at(r, r)] = s.sqrt();
            } else {
                env[at(r, c)] = s / env[at(c, c)];
            }
        }
    }
    // Forward (L y = b) and back (Lᵀ x = y) substitution, in the new order.
    let mut x = vec![0.0f64; size];
    for (v, rhs) in n.rhs.iter().enumerate() {
        for i in 0..k {
            x[pos[v] * k + i] = rhs[i];
        }
    }
    for r in 0..size {
        let mut s = x[r];
        for c in start[r]..r {
            s -= env[at(r, c)] * x[c];
        }
        x[r] = s / env[at(r, r)];
    }
    for r in (0..size).rev() {
        x[r] /= env[at(r, r)];
        let xr = x[r];
        for c in start[r]..r {
            x[c] -= env[at(r, c)] * xr;
        }
    }
    Some(
        (0..m)
            .map(|v| DVector::from_iterator(k, (0..k).map(|i| x[pos[v] * k + i])))
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;

    /// A random block system against the dense solve.
    #[test]
    fn direct_solve_matches_the_dense_solution() {
        let (m, k) = (9usize, 3usize);
        let mut seed = 7u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        // A chain with two cross-links, like a short lawnmower.
        let edges = [
            (0, 1),
            (1, 2),
            (2, 3),
            (3, 4),
            (4, 5),
            (5, 6),
            (6, 7),
            (7, 8),
            (0, 5),
            (2, 8),
        ];
        let mut dense = DMatrix::<f64>::zeros(m * k, m * k);
        let mut off = Vec::new();
        for &(a, b) in &edges {
            let blk = DMatrix::from_fn(k, k, |_, _| rnd());
            for i in 0..k {
                for j in 0..k {
                    dense[(a * k + i, b * k + j)] += blk[(i, j)];
                    dense[(b * k + j, a * k + i)] += blk[(i, j)];
                }
            }
            off.push((a, b, blk));
        }
        let mut diag = Vec::new();
        for v in 0..m {
            // Diagonally dominant, so positive definite.
            let g = DMatrix::from_fn(k, k, |_, _| rnd());
            let d = &g * g.transpose() + DMatrix::identity(k, k) * 10.0;
            for i in 0..k {
                for j in 0..k {
                    dense[(v * k + i, v * k + j)] += d[(i, j)];
                }
            }
            diag.push(d);
        }
        let rhs: Vec<DVector<f64>> = (0..m).map(|_| DVector::from_fn(k, |_, _| rnd())).collect();
        let lambda = 0.1;
        let mut damped = dense.clone();
        for v in 0..m {
            for i in 0..k {
                damped[(v * k + i, v * k + i)] += lambda * diag[v][(i, i)] + 1e-12;
            }
        }
        let b = DVector::from_iterator(m * k, rhs.iter().flat_map(|r| r.iter().copied()));
        let want = damped.lu().solve(&b).unwrap();
        let n = Normal { k, diag, off, rhs };
        let got = solve_direct(&n, lambda, usize::MAX).unwrap();
        for v in 0..m {
            for i in 0..k {
                // Exact arithmetic up to rounding on a well-conditioned 27 × 27 system.
                assert!((got[v][i] - want[v * k + i]).abs() < 1e-10, "{v} {i}");
            }
        }
        // An envelope budget too small is declined, not overrun.
        assert!(solve_direct(&n, lambda, 10).is_none());
    }
}
