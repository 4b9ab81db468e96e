//! The pairwise DTW matrix with *inter-sequence* vectorisation: one query
//! sequence is warped against [`LANES`] other sequences at once, the dynamic
//! programme's cells held as `[f64; LANES]` arrays that the compiler turns into
//! vector instructions (AVX2 where the CPU has it, chosen at run time with
//! `is_x86_feature_detected!`; the same code compiled for the baseline target
//! otherwise — no `std::simd`, stable Rust).
//!
//! The recurrence is [`super::distance`]'s scalar `dtw_symbols` cell for cell
//! (`min(min(D[i−1][j−1], D[i−1][j] + λ), D[i][j−1] + λ) + c(i, j)` in `f64`,
//! the first row and column peeled), so every value is **bit-for-bit** the
//! scalar path's (`min` of non-NaN values is exact and order-free, and DTW with
//! a symmetric step cost is the same computation transposed). How the lanes
//! share one pass:
//!
//! * the sequences are sorted by length and cut into groups of [`LANES`]
//!   consecutive ones, so a group's lengths are close; a group's columns are
//!   interleaved (`cols[j][lane]`), each lane padded to the group's longest
//!   length with its own last symbol;
//! * each query (every sequence sorted before the group's last member) runs
//!   its rows over all lanes at once; column `j` only depends on columns
//!   `≤ j`, so the padding never touches a lane's own cells and lane `l`'s
//!   distance is read at its own length, `D[n−1][len_l − 1]`;
//! * only pairs with the query sorted strictly before the lane are kept — each
//!   unordered pair is computed once; groups run on the rayon pool.
//!
//! Sequences that are empty, or distances other than DTW, take the scalar
//! [`Distance::between`] path ([`pairwise`] decides).

use rayon::prelude::*;

use super::cluster::Matrix;
use super::distance::Distance;

/// Sequences warped at once (two AVX2 registers of four `f64` each: two
/// independent dependency chains per column).
pub const LANES: usize = 8;

/// The pairwise distance matrix of `seqs` (symbol sequences, step cost
/// `table[a * symbols + b]`): the vectorised pass for DTW over non-empty
/// sequences, [`Matrix::build`] over [`Distance::between`] otherwise. Same
/// values either way.
pub fn pairwise(seqs: &[&[u32]], table: &[f32], symbols: usize, dist: Distance) -> Matrix {
    pairwise_rows(seqs, None, table, symbols, dist)
}

/// [`pairwise`] when the symbols' feature rows are known (`rows[s]`, what
/// `abstraction::symbolise` builds the Hamming table from): when every row has
/// the same width ≤ 16 and every level is ≤ 15, the step cost is computed from
/// the rows packed four bits per feature (`popcount` of the differing nibbles,
/// then the table's own value for that count), so the pass reads no table at
/// all — the table of 1,000 trajectories can hold millions of cells, far
/// beyond the caches. Otherwise, or when the table is not that Hamming table,
/// as [`pairwise`].
pub fn pairwise_rows(
    seqs: &[&[u32]],
    rows: Option<&[Vec<u8>]>,
    table: &[f32],
    symbols: usize,
    dist: Distance,
) -> Matrix {
    match dist {
        Distance::Dtw { penalty }
            if seqs.iter().all(|s| !s.is_empty())
                && seqs
                    .iter()
                    .flat_map(|s| s.iter())
                    .all(|&v| (v as usize) < symbols)
                && table.len() >= symbols * symbols =>
        {
            let cost = match rows.and_then(|r| packed(r, table, symbols)) {
                Some((packed, lut)) => Cost::Packed {
                    packed,
                    lut: Box::new(lut),
                },
                None => Cost::Table { table, symbols },
            };
            dtw_matrix(seqs, &cost, penalty)
        }
        _ => Matrix::build(seqs.len(), |i, j| {
            dist.between(seqs[i], seqs[j], table, symbols)
        }),
    }
}

/// Nibble mask: the lowest bit of every 4-bit field.
const NIBBLES: u64 = 0x1111_1111_1111_1111;

/// The rows packed four bits per feature and the step cost per number of
/// differing features, when the rows allow it and the table is their Hamming
/// table (checked on the diagonal and on a sample of cells; the cost of a
/// count is the table's `f32` value, widened as the scalar path does).
fn packed(rows: &[Vec<u8>], table: &[f32], symbols: usize) -> Option<(Vec<u64>, [f64; 32])> {
    let width = rows.first()?.len();
    if rows.len() != symbols
        || width == 0
        || width > 16
        || rows
            .iter()
            .any(|r| r.len() != width || r.iter().any(|&v| v > 15))
    {
        return None;
    }
    let packed: Vec<u64> = rows
        .iter()
        .map(|r| {
            r.iter()
                .enumerate()
                .fold(0u64, |acc, (f, &v)| acc | (u64::from(v) << (4 * f)))
        })
        .collect();
    let mut lut = [0f64; 32];
    for (k, v) in lut.iter_mut().enumerate().take(width + 1) {
        *v = f64::from((k as f64 / width as f64) as f32);
    }
    // the table must be exactly this cost (every cell of a stride through it)
    let step = (symbols * symbols / 4096).max(1);
    for c in (0..symbols * symbols).step_by(step) {
        let (a, b) = (c / symbols, c % symbols);
        if f64::from(table[c]) != lut[differing(packed[a], packed[b])] {
            return None;
        }
    }
    Some((packed, lut))
}

/// Number of differing 4-bit fields of `a` and `b`.
#[inline(always)]
fn differing(a: u64, b: u64) -> usize {
    let mut t = a ^ b;
    t |= t >> 1;
    t |= t >> 2;
    ((t & NIBBLES).count_ones() & 31) as usize
}

/// Where the step costs come from.
enum Cost<'a> {
    /// The symbol table.
    Table {
        /// `table[a * symbols + b]`.
        table: &'a [f32],
        /// Number of symbols.
        symbols: usize,
    },
    /// Packed feature rows and the cost per number of differing features.
    Packed {
        /// Row of each symbol, four bits per feature.
        packed: Vec<u64>,
        /// Cost of `k` differing features (boxed: the table variant is a slice).
        lut: Box<[f64; 32]>,
    },
}

/// One group of lanes: the sorted positions of its members, their lengths and
/// their interleaved (padded) columns.
struct Group {
    members: [usize; LANES],
    lens: [usize; LANES],
    cols: Vec<[u32; LANES]>,
    /// The same columns packed (with [`Cost::Packed`]).
    packed: Vec<[u64; LANES]>,
}

/// The vectorised DTW matrix (every sequence non-empty, every symbol
/// `< symbols`).
fn dtw_matrix(seqs: &[&[u32]], cost: &Cost, lambda: f64) -> Matrix {
    let n = seqs.len();
    let mut d = vec![0f32; n * n];
    if n < 2 {
        return Matrix { n, d };
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by_key(|&i| (seqs[i].len(), i));
    let groups: Vec<Group> = order
        .chunks(LANES)
        .enumerate()
        .map(|(g, chunk)| {
            let mut members = [0usize; LANES];
            let mut lens = [0usize; LANES];
            for l in 0..LANES {
                // a short last group repeats its last member (results dropped)
                let k = l.min(chunk.len() - 1);
                members[l] = g * LANES + k;
                lens[l] = seqs[chunk[k]].len();
            }
            let width = lens.iter().copied().max().unwrap_or(1);
            let cols: Vec<[u32; LANES]> = (0..width)
                .map(|j| {
                    std::array::from_fn(|l| {
                        let s = seqs[order[members[l]]];
                        s[j.min(s.len() - 1)]
                    })
                })
                .collect();
            let packed = match cost {
                Cost::Packed { packed, .. } => cols
                    .iter()
                    .map(|c| std::array::from_fn(|l| packed[c[l] as usize]))
                    .collect(),
                Cost::Table { .. } => Vec::new(),
            };
            Group {
                members,
                lens,
                cols,
                packed,
            }
        })
        .collect();
    let results: Vec<Vec<(usize, usize, f32)>> = groups
        .par_iter()
        .map(|g| {
            let last = g.members[LANES - 1];
            let mut out = Vec::with_capacity(last * LANES);
            let mut prev = vec![[0.0f64; LANES]; g.cols.len()];
            let mut cur = vec![[0.0f64; LANES]; g.cols.len()];
            for q in 0..last {
                let query = seqs[order[q]];
                warp(query, g, cost, lambda, &mut prev, &mut cur);
                // `l` indexes three per-lane arrays at once (members, lens, cur's rows).
                #[allow(clippy::needless_range_loop)]
                for l in 0..LANES {
                    let r = g.members[l];
                    // each pair once (query before lane); padding lanes repeat
                    if r > q && (l == 0 || g.members[l - 1] != r) {
                        let len = g.lens[l];
                        let v = cur[len - 1][l] / query.len().max(len) as f64;
                        out.push((order[q], order[r], v as f32));
                    }
                }
            }
            out
        })
        .collect();
    for (i, j, v) in results.into_iter().flatten() {
        d[i * n + j] = v;
        d[j * n + i] = v;
    }
    Matrix { n, d }
}

/// Runs the DP of `query` against a group's columns; the last row ends in `cur`.
fn warp(
    query: &[u32],
    g: &Group,
    cost: &Cost,
    lambda: f64,
    prev: &mut Vec<[f64; LANES]>,
    cur: &mut Vec<[f64; LANES]>,
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("popcnt")
    {
        // SAFETY: the CPU has AVX2 and POPCNT (checked just above).
        unsafe { warp_avx2(query, g, cost, lambda, prev, cur) };
        return;
    }
    warp_any(query, g, cost, lambda, prev, cur);
}

/// [`warp_any`] compiled with AVX2 and POPCNT.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,popcnt")]
fn warp_avx2(
    query: &[u32],
    g: &Group,
    cost: &Cost,
    lambda: f64,
    prev: &mut Vec<[f64; LANES]>,
    cur: &mut Vec<[f64; LANES]>,
) {
    warp_any(query, g, cost, lambda, prev, cur);
}

/// The lanes' DP with the step costs of `cost` (portable code, vectorised by
/// the compiler for whatever target features its caller enables).
#[inline(always)]
fn warp_any(
    query: &[u32],
    g: &Group,
    cost: &Cost,
    lambda: f64,
    prev: &mut Vec<[f64; LANES]>,
    cur: &mut Vec<[f64; LANES]>,
) {
    match cost {
        Cost::Table { table, symbols } => {
            let row_of = |s: u32| &table[s as usize * symbols..(s as usize + 1) * symbols];
            warp_lanes(
                query.len(),
                g.cols.len(),
                |i, j| {
                    let (row, col) = (row_of(query[i]), &g.cols[j]);
                    std::array::from_fn(|l| f64::from(row[col[l] as usize]))
                },
                lambda,
                prev,
                cur,
            );
        }
        Cost::Packed { packed, lut } => {
            warp_lanes(
                query.len(),
                g.packed.len(),
                |i, j| {
                    let (q, col) = (packed[query[i] as usize], &g.packed[j]);
                    std::array::from_fn(|l| lut[differing(q, col[l])])
                },
                lambda,
                prev,
                cur,
            );
        }
    }
}

/// `a` when `a < b`, else `b`: `f64::min` for the non-NaN values of the DP,
/// in a form that maps onto one vector `min` instruction.
#[inline(always)]
fn lo(a: f64, b: f64) -> f64 {
    if a < b { a } else { b }
}

/// The DP over `n` rows and `m` columns of lanes, `cost(i, j)` the lanes' step
/// costs of cell `(i, j)` (see the module docs).
#[inline(always)]
fn warp_lanes(
    n: usize,
    m: usize,
    cost: impl Fn(usize, usize) -> [f64; LANES],
    lambda: f64,
    prev: &mut Vec<[f64; LANES]>,
    cur: &mut Vec<[f64; LANES]>,
) {
    cur[0] = cost(0, 0);
    for j in 1..m {
        let c = cost(0, j);
        let left = cur[j - 1];
        cur[j] = std::array::from_fn(|l| left[l] + lambda + c[l]);
    }
    for i in 1..n {
        std::mem::swap(prev, cur);
        let (p, c) = (&prev[..m], &mut cur[..m]);
        let c0 = cost(i, 0);
        let mut left: [f64; LANES] = std::array::from_fn(|l| p[0][l] + lambda + c0[l]);
        c[0] = left;
        for j in 1..m {
            let cij = cost(i, j);
            let (diag, up) = (p[j - 1], p[j]);
            left =
                std::array::from_fn(|l| lo(lo(diag[l], up[l] + lambda), left[l] + lambda) + cij[l]);
            c[j] = left;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Random feature rows and their Hamming step costs (the pipeline's table).
    fn table(
        rng: &mut impl Rng,
        symbols: usize,
        width: usize,
        top: u8,
    ) -> (Vec<Vec<u8>>, Vec<f32>) {
        let rows: Vec<Vec<u8>> = (0..symbols)
            .map(|_| (0..width).map(|_| rng.random_range(0..=top)).collect())
            .collect();
        let mut t = vec![0f32; symbols * symbols];
        for a in 0..symbols {
            for b in 0..symbols {
                t[a * symbols + b] = super::super::abstraction::hamming(&rows[a], &rows[b]) as f32;
            }
        }
        (rows, t)
    }

    #[test]
    fn the_lanes_give_the_scalar_matrix_bit_for_bit() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(16);
        let symbols = 23;
        // 13 features with levels ≤ 3 (packed path) and 5 with levels up to 20 (table path)
        let (rows, t) = table(&mut rng, symbols, 13, 3);
        let (wide_rows, wide_t) = table(&mut rng, symbols, 5, 20);
        // 61 sequences: not a multiple of the lanes, lengths 1..64 with repeats
        let seqs: Vec<Vec<u32>> = (0..61)
            .map(|_| {
                let n = rng.random_range(1..=64);
                (0..n)
                    .map(|_| rng.random_range(0..symbols as u32))
                    .collect()
            })
            .collect();
        let refs: Vec<&[u32]> = seqs.iter().map(Vec::as_slice).collect();
        assert!(packed(&rows, &t, symbols).is_some());
        assert!(packed(&wide_rows, &wide_t, symbols).is_none());
        // rows that do not match the table are not used
        assert!(packed(&rows, &wide_t, symbols).is_none());
        for penalty in [0.5, 0.3, 0.0] {
            let dist = Distance::Dtw { penalty };
            for (rows, t) in [(&rows, &t), (&wide_rows, &wide_t)] {
                let scalar = Matrix::build(refs.len(), |i, j| {
                    dist.between(refs[i], refs[j], t, symbols)
                });
                for fast in [
                    pairwise(&refs, t, symbols, dist),
                    pairwise_rows(&refs, Some(rows), t, symbols, dist),
                ] {
                    assert_eq!(fast.n, scalar.n);
                    for (k, (a, b)) in fast.d.iter().zip(&scalar.d).enumerate() {
                        assert_eq!(
                            a.to_bits(),
                            b.to_bits(),
                            "cell {k}: {a} vs {b} (λ = {penalty})"
                        );
                    }
                    // and the f64 value itself, for a few pairs (before the f32 store)
                    for (i, j) in [(0, 1), (5, 60), (33, 12)] {
                        let e = dist.between(refs[i], refs[j], t, symbols);
                        assert_eq!(fast.get(i, j), f64::from(e as f32));
                    }
                }
            }
        }
        // an empty sequence takes the scalar path
        let with_empty: Vec<&[u32]> = vec![&[], &[1, 2], &[3]];
        let m = pairwise_rows(
            &with_empty,
            Some(&rows),
            &t,
            symbols,
            Distance::Dtw { penalty: 0.5 },
        );
        assert_eq!(m.get(0, 1), 1.0);
        // a tiny matrix (fewer sequences than lanes)
        let two: Vec<&[u32]> = vec![&[1, 2, 3], &[1, 3]];
        let m = pairwise_rows(
            &two,
            Some(&rows),
            &t,
            symbols,
            Distance::Dtw { penalty: 0.5 },
        );
        let e = Distance::Dtw { penalty: 0.5 }.between(two[0], two[1], &t, symbols);
        assert_eq!(m.get(0, 1), f64::from(e as f32));
        assert_eq!(m.get(1, 0), m.get(0, 1));
    }
}
