//! The search engine shared by the learners: bottom-up enumeration of formulas
//! by size with semantic de-duplication, then a Boolean set-cover stage (the
//! approach of the Bolt tool).
//!
//! Level `s` enumerates every formula of size `s` whose children are the stored
//! representatives of smaller sizes. Two formulas with the same truth values on
//! every position of every trace (the same *characteristic* bit vector) are
//! interchangeable inside any larger formula, so only the first (smallest) one
//! is kept. Hence, as long as every level below `s` was enumerated completely,
//! the first formula found at level `s` that classifies the sample within the
//! error budget is a smallest one (`optimal = true` in the result).
//!
//! When a level would cost more than a share of the remaining time, or the
//! memory budget is full, enumeration stops there and the set-cover stage takes
//! over for larger sizes: it combines stored formulas with `|` (the union of
//! their trace sets covers the positives, with few negatives), `&` (dually) and
//! `->` (an antecedent whose negation is nearly negative-free), up to three
//! parts, by exact depth-first search over the trace-level bitsets. The result
//! is then no longer guaranteed smallest (`optimal = false`). The search is
//! anytime: at the deadline it returns the best formula seen (fewest errors,
//! then smallest).

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};
use std::time::{Duration, Instant};

use rayon::prelude::*;

use super::eval::{self, Bits, Layout};
use super::formula::{Formula, Op, OpSet};

/// Limits of one search.
#[derive(Debug, Clone)]
pub struct SearchConfig {
    /// Largest formula size considered.
    pub max_size: usize,
    /// Largest misclassified fraction accepted (0 = exact separation).
    pub max_error: f64,
    /// Wall-clock limit; the best formula so far is returned when it passes.
    pub timeout: Duration,
    /// Memory budget for stored characteristic vectors, in 64-bit words.
    pub memory_words: usize,
    /// Largest number of parts the set-cover stage combines (2 or 3).
    pub cover_parts: usize,
    /// Operators allowed.
    pub ops: OpSet,
}

impl Default for SearchConfig {
    fn default() -> Self {
        SearchConfig {
            max_size: 10,
            max_error: 0.0,
            timeout: Duration::from_secs(60),
            memory_words: 1 << 25,
            cover_parts: 3,
            ops: OpSet::default(),
        }
    }
}

/// What a search returns.
#[derive(Debug, Clone)]
pub struct SearchResult {
    /// The formula.
    pub formula: Formula,
    /// Misclassified traces.
    pub errors: usize,
    /// Whether `errors` is within the budget `max_error`.
    pub within_budget: bool,
    /// Whether the formula is proven smallest among those within the budget.
    pub optimal: bool,
    /// Whether the time limit stopped or curtailed the search (the deadline
    /// passed, or a level was left to the set-cover stage for lack of time).
    pub timed_out: bool,
    /// Largest size enumerated completely.
    pub complete_size: usize,
    /// Distinct characteristic vectors stored.
    pub classes: usize,
}

#[derive(Debug, Clone, Copy)]
enum Node {
    Leaf(u32),
    Un(Op, u32),
    Bin(Op, u32, u32),
}

#[derive(Default)]
struct IdHasher(u64);
impl Hasher for IdHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, _: &[u8]) {
        unreachable!("IdHasher only hashes u64 keys")
    }
    fn write_u64(&mut self, x: u64) {
        self.0 = x;
    }
}
type IdMap<V> = HashMap<u64, V, BuildHasherDefault<IdHasher>>;

fn hash_words(v: &[u64]) -> u64 {
    let mut h: u64 = 0x243f_6a88_85a3_08d3 ^ (v.len() as u64);
    for &w in v {
        h = (h ^ w).wrapping_mul(0x9e37_79b9_7f4a_7c15);
        h ^= h >> 31;
    }
    h
}

/// A labelled set of traces prepared for search: leaves and their vectors.
pub struct Problem {
    /// Word layout of the traces (positives first).
    pub layout: Layout,
    /// Number of positive traces (the first `npos` traces).
    pub npos: usize,
    /// Leaf formulas (atoms, predicates) and their characteristic vectors.
    pub leaves: Vec<(Formula, Bits)>,
    /// Per-trace weight (number of identical traces folded into it); 1 if unused.
    pub weights: Option<Vec<u32>>,
}

/// The enumerator's state: stored representatives and their vectors.
struct Store<'p> {
    p: &'p Problem,
    w: usize,
    tw: usize,
    vecs: Vec<u64>,
    tbits: Vec<u64>,
    nodes: Vec<Node>,
    sizes: Vec<u8>,
    by_size: Vec<Vec<u32>>,
    table: IdMap<u32>,
    chain: Vec<u32>,
    posmask: Vec<u64>,
    negmask: Vec<u64>,
    full: bool,
}

const NIL: u32 = u32::MAX;

impl<'p> Store<'p> {
    fn new(p: &'p Problem) -> Self {
        let w = p.layout.words();
        let tw = p.layout.trace_words();
        let t = p.layout.traces();
        let mut posmask = vec![0u64; tw];
        let mut negmask = vec![0u64; tw];
        for i in 0..t {
            if i < p.npos {
                posmask[i / 64] |= 1 << (i % 64);
            } else {
                negmask[i / 64] |= 1 << (i % 64);
            }
        }
        Store {
            p,
            w,
            tw,
            vecs: Vec::new(),
            tbits: Vec::new(),
            nodes: Vec::new(),
            sizes: Vec::new(),
            by_size: vec![Vec::new(); 2],
            table: IdMap::default(),
            chain: Vec::new(),
            posmask,
            negmask,
            full: false,
        }
    }

    fn vec(&self, c: u32) -> &[u64] {
        let i = c as usize * self.w;
        &self.vecs[i..i + self.w]
    }
    fn tb(&self, c: u32) -> &[u64] {
        let i = c as usize * self.tw;
        &self.tbits[i..i + self.tw]
    }

    fn find(&self, h: u64, v: &[u64]) -> bool {
        let mut c = self.table.get(&h).copied().unwrap_or(NIL);
        while c != NIL {
            if self.vec(c) == v {
                return true;
            }
            c = self.chain[c as usize];
        }
        false
    }

    fn insert(&mut self, h: u64, node: Node, size: usize, v: &[u64], tb: &[u64]) -> Option<u32> {
        if self.find(h, v) {
            return None;
        }
        let id = self.nodes.len() as u32;
        self.vecs.extend_from_slice(v);
        self.tbits.extend_from_slice(tb);
        self.nodes.push(node);
        self.sizes.push(size as u8);
        let prev = self.table.insert(h, id).unwrap_or(NIL);
        self.chain.push(prev);
        while self.by_size.len() <= size {
            self.by_size.push(Vec::new());
        }
        self.by_size[size].push(id);
        Some(id)
    }

    fn node_size(&self, node: Node) -> usize {
        match node {
            Node::Leaf(_) => 1,
            Node::Un(_, a) => 1 + self.sizes[a as usize] as usize,
            Node::Bin(_, a, b) => {
                1 + self.sizes[a as usize] as usize + self.sizes[b as usize] as usize
            }
        }
    }

    fn errors_of(&self, tb: &[u64]) -> usize {
        count_errors(tb, &self.posmask, &self.negmask, self.p.weights.as_deref())
    }

    fn formula(&self, node: Node) -> Formula {
        match node {
            Node::Leaf(i) => self.p.leaves[i as usize].0.clone(),
            Node::Un(op, a) => {
                let a = self.formula(self.nodes[a as usize]);
                match op {
                    Op::Not => Formula::not(a),
                    Op::Next => Formula::next(a),
                    Op::Finally => Formula::finally(a),
                    _ => Formula::globally(a),
                }
            }
            Node::Bin(op, a, b) => {
                let a = self.formula(self.nodes[a as usize]);
                let b = self.formula(self.nodes[b as usize]);
                match op {
                    Op::And => Formula::and(a, b),
                    Op::Or => Formula::or(a, b),
                    Op::Implies => Formula::implies(a, b),
                    _ => Formula::until(a, b),
                }
            }
        }
    }

    fn apply(&self, node: Node, out: &mut [u64]) {
        let l = &self.p.layout;
        match node {
            Node::Leaf(i) => out.copy_from_slice(&self.p.leaves[i as usize].1),
            Node::Un(op, a) => {
                let a = self.vec(a);
                match op {
                    Op::Not => eval::not(l, a, out),
                    Op::Next => eval::next(l, a, out),
                    Op::Finally => eval::finally(l, a, out),
                    _ => eval::globally(l, a, out),
                }
            }
            Node::Bin(op, a, b) => {
                let (a, b) = (self.vec(a), self.vec(b));
                match op {
                    Op::And => eval::and(a, b, out),
                    Op::Or => eval::or(a, b, out),
                    Op::Implies => eval::implies(l, a, b, out),
                    _ => eval::until(l, a, b, out),
                }
            }
        }
    }
}

/// Misclassified (weighted) traces of a trace-level bitset.
fn count_errors(tb: &[u64], pos: &[u64], neg: &[u64], weights: Option<&[u32]>) -> usize {
    match weights {
        None => tb
            .iter()
            .zip(pos)
            .zip(neg)
            .map(|((&t, &p), &n)| ((!t & p).count_ones() + (t & n).count_ones()) as usize)
            .sum(),
        Some(wts) => {
            let mut e = 0usize;
            for (j, ((&t, &p), &n)) in tb.iter().zip(pos).zip(neg).enumerate() {
                let mut bad = (!t & p) | (t & n);
                while bad != 0 {
                    let b = bad.trailing_zeros() as usize;
                    e += wts[j * 64 + b] as usize;
                    bad &= bad - 1;
                }
            }
            e
        }
    }
}

fn weighted_count(bits: &[u64], weights: Option<&[u32]>) -> usize {
    match weights {
        None => bits.iter().map(|w| w.count_ones() as usize).sum(),
        Some(wts) => {
            let mut e = 0;
            for (j, &w) in bits.iter().enumerate() {
                let mut b = w;
                while b != 0 {
                    e += wts[j * 64 + b.trailing_zeros() as usize] as usize;
                    b &= b - 1;
                }
            }
            e
        }
    }
}

/// Candidate formulas of level `s`, generated lazily in a fixed order.
struct CandGen {
    s: usize,
    un: Vec<Op>,
    bin: Vec<Op>,
    /// 0: unary phase; then binary phase with left size `i`.
    i: usize,
    /// Index into the current left list.
    a: usize,
}

impl CandGen {
    fn new(s: usize, ops: &OpSet) -> Self {
        let un = [Op::Not, Op::Next, Op::Finally, Op::Globally]
            .into_iter()
            .filter(|o| ops.contains(*o))
            .collect();
        let bin = [Op::And, Op::Or, Op::Implies, Op::Until]
            .into_iter()
            .filter(|o| ops.contains(*o))
            .collect();
        CandGen {
            s,
            un,
            bin,
            i: 0,
            a: 0,
        }
    }

    /// Appends up to about `max` candidates to `out`; returns false when exhausted.
    fn next_chunk(&mut self, st: &Store, max: usize, out: &mut Vec<Node>) -> bool {
        out.clear();
        let s = self.s;
        let empty: Vec<u32> = Vec::new();
        let list = |k: usize| st.by_size.get(k).unwrap_or(&empty);
        while out.len() < max {
            if self.i == 0 {
                let prev = if s >= 2 { list(s - 1) } else { &empty };
                if self.a >= prev.len() {
                    self.i = 1;
                    self.a = 0;
                    continue;
                }
                let c = prev[self.a];
                self.a += 1;
                for &op in &self.un {
                    // Syntactic shortcuts that can never give a new class.
                    if let Node::Un(inner, _) = st.nodes[c as usize]
                        && inner == op
                        && op != Op::Next
                    {
                        continue; // !!a = a, FFa = Fa, GGa = Ga
                    }
                    out.push(Node::Un(op, c));
                }
                continue;
            }
            if s < 3 || self.i > s - 2 {
                return !out.is_empty();
            }
            let (i, j) = (self.i, s - 1 - self.i);
            let (ai, bj) = (list(i), list(j));
            if self.a >= ai.len() {
                self.i += 1;
                self.a = 0;
                continue;
            }
            let a = ai[self.a];
            self.a += 1;
            for &b in bj {
                if a == b {
                    continue;
                }
                for &op in &self.bin {
                    let commutative = matches!(op, Op::And | Op::Or);
                    if commutative && (i > j || (i == j && a > b)) {
                        continue;
                    }
                    out.push(Node::Bin(op, a, b));
                }
            }
        }
        true
    }
}

fn level_count(st: &Store, s: usize, ops: &OpSet) -> f64 {
    let n = |k: usize| st.by_size.get(k).map_or(0, |v| v.len()) as f64;
    let nu = [Op::Not, Op::Next, Op::Finally, Op::Globally]
        .iter()
        .filter(|o| ops.contains(**o))
        .count() as f64;
    let comm = [Op::And, Op::Or]
        .iter()
        .filter(|o| ops.contains(**o))
        .count() as f64;
    let ord = [Op::Implies, Op::Until]
        .iter()
        .filter(|o| ops.contains(**o))
        .count() as f64;
    let mut c = if s >= 2 { nu * n(s - 1) } else { 0.0 };
    if s >= 3 {
        for i in 1..=(s - 2) {
            let j = s - 1 - i;
            c += n(i) * n(j) * (ord + comm / 2.0);
        }
    }
    c
}

/// Called for each new class: (store, node, errors, trace-level bits) → stop?
type Visitor<'v> = dyn FnMut(&Store, Node, usize, &[u64]) -> bool + 'v;

/// A new class computed by a worker: (hash, node, vector, trace bits, errors).
type Fresh = (u64, Node, Vec<u64>, Vec<u64>, usize);

/// Outcome of enumerating one level.
struct LevelOutcome {
    /// Every candidate was generated, and every new class stored.
    complete: bool,
    /// The deadline stopped it.
    timed_out: bool,
    /// The visitor asked to stop.
    stopped: bool,
    /// Candidates generated.
    candidates: usize,
}

/// Enumerates level `s` from the stored classes, storing new classes within the
/// memory budget and calling `visit(store, node, errors, trace_bits)` for each
/// new class in a deterministic order; `visit` returns true to stop after the
/// current chunk.
fn run_level(
    st: &mut Store,
    s: usize,
    cfg: &SearchConfig,
    deadline: Instant,
    visit: &mut Visitor,
) -> LevelOutcome {
    let (w, tw) = (st.w, st.tw);
    let mut gen_ = CandGen::new(s, &cfg.ops);
    let chunk = (1usize << 16) / w.max(1) + 64;
    let mut out = LevelOutcome {
        complete: true,
        timed_out: false,
        stopped: false,
        candidates: 0,
    };
    let mut part: Vec<Node> = Vec::new();
    loop {
        let more = gen_.next_chunk(st, chunk, &mut part);
        if part.is_empty() && !more {
            break;
        }
        out.candidates += part.len();
        if Instant::now() >= deadline {
            out.timed_out = true;
            out.complete = false;
            break;
        }
        let stref = &*st;
        let results: Vec<Fresh> = part
            .par_iter()
            .map_init(
                || vec![0u64; w],
                |buf, &node| {
                    stref.apply(node, buf);
                    let h = hash_words(buf);
                    if stref.find(h, buf) {
                        return None;
                    }
                    let mut tb = vec![0u64; tw];
                    stref.p.layout.trace_bits(buf, &mut tb);
                    let e = stref.errors_of(&tb);
                    Some((h, node, buf.clone(), tb, e))
                },
            )
            .flatten()
            .collect();
        for (h, node, v, tb, e) in results {
            if st.find(h, &v) {
                continue; // found twice in this chunk
            }
            if visit(st, node, e, &tb) {
                out.stopped = true;
            }
            if (st.vecs.len() + w) > cfg.memory_words || st.nodes.len() >= (u32::MAX as usize - 1) {
                st.full = true;
                out.complete = false;
            } else {
                st.insert(h, node, s, &v, &tb);
            }
        }
        if out.stopped || !more {
            if out.stopped {
                out.complete = false;
            }
            break;
        }
    }
    out
}

/// Stores the leaves as level 1; calls `visit` for each distinct one.
fn run_leaves(st: &mut Store, visit: &mut Visitor) -> bool {
    let p = st.p;
    let mut tb = vec![0u64; st.tw];
    let mut stop = false;
    for (i, (_, v)) in p.leaves.iter().enumerate() {
        p.layout.trace_bits(v, &mut tb);
        let e = st.errors_of(&tb);
        let h = hash_words(v);
        if st.find(h, v) {
            continue;
        }
        stop |= visit(st, Node::Leaf(i as u32), e, &tb);
        st.insert(h, Node::Leaf(i as u32), 1, v, &tb);
    }
    stop
}

/// Decides whether level `s` can be enumerated completely in the time left.
fn affordable(
    st: &Store,
    s: usize,
    cfg: &SearchConfig,
    ns_per_word: f64,
    deadline: Instant,
) -> bool {
    let remaining = deadline
        .saturating_duration_since(Instant::now())
        .as_secs_f64();
    let count = level_count(st, s, &cfg.ops);
    let est = count * (st.w as f64) * ns_per_word * 1e-9;
    !st.full && est <= 0.35 * remaining && count <= 5e7
}

/// Updates the cost estimate (ns per candidate per word) from a level that took
/// long enough to measure (≥ 20 ms: shorter levels are dominated by scheduling
/// noise on a shared machine), clamped to a plausible range.
fn measured_cost(prev: f64, elapsed: f64, candidates: usize, w: usize) -> f64 {
    if candidates == 0 || elapsed < 0.02 {
        return prev;
    }
    (elapsed * 1e9 / (candidates as f64 * w as f64)).clamp(0.05, 100.0)
}

/// Runs the search on a prepared problem.
pub fn search(p: &Problem, cfg: &SearchConfig) -> SearchResult {
    let start = Instant::now();
    let deadline = start + cfg.timeout;
    let total = p
        .weights
        .as_ref()
        .map_or(p.layout.traces(), |w| w.iter().map(|&x| x as usize).sum());
    let allowed = ((cfg.max_error.max(0.0) * total as f64) + 1e-9).floor() as usize;
    let mut st = Store::new(p);
    let mut best: (Option<Formula>, usize, usize) = (None, usize::MAX, usize::MAX); // formula, errors, size
    let mut complete_size = 0usize; // all levels ≤ this enumerated and stored completely
    let mut ns_per_word = 2.0f64; // measured cost of one candidate per vector word
    let mut timed_out = false;

    let finish = |st: &Store,
                  best: (Option<Formula>, usize, usize),
                  optimal: bool,
                  timed_out: bool,
                  complete_size: usize| {
        let errors = if best.1 == usize::MAX { total } else { best.1 };
        SearchResult {
            formula: best.0.unwrap_or(Formula::True),
            errors,
            within_budget: errors <= allowed,
            optimal: optimal && errors <= allowed,
            timed_out,
            complete_size,
            classes: st.nodes.len(),
        }
    };

    let mut found: Option<(Formula, usize)> = None;
    {
        let mut visit = |st: &Store, node: Node, e: usize, _tb: &[u64]| {
            let size = st.node_size(node);
            if e < best.1 || (e == best.1 && size < best.2) {
                best = (Some(st.formula(node)), e, size);
            }
            if e <= allowed && found.as_ref().is_none_or(|(_, fe)| e < *fe) {
                found = Some((st.formula(node), e));
            }
            found.is_some()
        };
        run_leaves(&mut st, &mut visit);
    }
    if cfg.max_size >= 1 {
        complete_size = 1;
    }
    if let Some((f, e)) = found.take() {
        return finish(&st, (Some(f), e, 1), true, false, complete_size);
    }

    let mut enumerating = true;
    for s in 2..=cfg.max_size {
        if Instant::now() >= deadline {
            timed_out = true;
            break;
        }
        let full_level =
            enumerating && complete_size == s - 1 && affordable(&st, s, cfg, ns_per_word, deadline);
        if !full_level {
            if enumerating && !st.full {
                // Enumeration stops for lack of time (not memory): the limit curtailed the search.
                timed_out = true;
            }
            enumerating = false;
            if let Some((f, e)) = cover_search(&st, s, allowed, cfg, deadline) {
                return finish(&st, (Some(f), e, s), false, timed_out, complete_size);
            }
            if Instant::now() >= deadline {
                timed_out = true;
                break;
            }
            continue;
        }
        let t0 = Instant::now();
        let outcome = {
            let mut visit = |st: &Store, node: Node, e: usize, _tb: &[u64]| {
                if e < best.1 || (e == best.1 && s < best.2) {
                    best = (Some(st.formula(node)), e, s);
                }
                if e <= allowed && found.as_ref().is_none_or(|(_, fe)| e < *fe) {
                    found = Some((st.formula(node), e));
                }
                found.is_some()
            };
            run_level(&mut st, s, cfg, deadline, &mut visit)
        };
        let elapsed = t0.elapsed().as_secs_f64();
        ns_per_word = measured_cost(ns_per_word, elapsed, outcome.candidates, st.w);
        if let Some((f, e)) = found.take() {
            let optimal = complete_size == s - 1;
            return finish(&st, (Some(f), e, s), optimal, false, complete_size);
        }
        if outcome.complete && complete_size == s - 1 {
            complete_size = s;
        }
        if outcome.timed_out {
            timed_out = true;
            break;
        }
    }
    finish(&st, best, false, timed_out, complete_size)
}

/// Formulas enumerated up to a size, de-duplicated by their trace-level truth
/// values (one smallest formula per distinct set of satisfying traces).
pub struct Languages {
    /// (formula, size, trace-level bitset) for each kept language, by size.
    pub items: Vec<(Formula, usize, Vec<u64>)>,
    /// Largest size enumerated completely.
    pub complete_size: usize,
    /// Whether the deadline stopped the enumeration.
    pub timed_out: bool,
}

/// Enumerates formulas up to `cfg.max_size`, keeping those whose trace-level
/// bitset passes `keep`, one (smallest) formula per distinct bitset.
pub fn enumerate_languages(
    p: &Problem,
    cfg: &SearchConfig,
    keep: &dyn Fn(&[u64]) -> bool,
) -> Languages {
    let deadline = Instant::now() + cfg.timeout;
    let mut st = Store::new(p);
    let mut seen: IdMap<Vec<usize>> = IdMap::default();
    let mut items: Vec<(Formula, usize, Vec<u64>)> = Vec::new();
    let mut complete_size = 0;
    let mut timed_out = false;
    let mut visit = |st: &Store, node: Node, _e: usize, tb: &[u64]| {
        if keep(tb) {
            let h = hash_words(tb);
            let e = seen.entry(h).or_default();
            if !e.iter().any(|&i| items[i].2 == tb) {
                e.push(items.len());
                items.push((st.formula(node), st.node_size(node), tb.to_vec()));
            }
        }
        false
    };
    run_leaves(&mut st, &mut visit);
    if cfg.max_size >= 1 {
        complete_size = 1;
    }
    let mut ns_per_word = 2.0;
    for s in 2..=cfg.max_size {
        if complete_size != s - 1 || !affordable(&st, s, cfg, ns_per_word, deadline) {
            break;
        }
        let t0 = Instant::now();
        let o = run_level(&mut st, s, cfg, deadline, &mut visit);
        let elapsed = t0.elapsed().as_secs_f64();
        ns_per_word = measured_cost(ns_per_word, elapsed, o.candidates, st.w);
        if o.complete {
            complete_size = s;
        }
        if o.timed_out {
            timed_out = true;
            break;
        }
    }
    Languages {
        items,
        complete_size,
        timed_out,
    }
}

/// One part of a set cover: a stored class, maybe used negated as an antecedent.
#[derive(Clone)]
struct Part {
    class: u32,
    size: usize,
    antecedent: bool,
    bits: Vec<u64>,
}

/// Looks for a Boolean combination of stored formulas of total size ≤ `s`
/// (exactly `s` is what is new at this level) within the error budget.
fn cover_search(
    st: &Store,
    s: usize,
    allowed: usize,
    cfg: &SearchConfig,
    deadline: Instant,
) -> Option<(Formula, usize)> {
    let tw = st.tw;
    let wts = st.p.weights.as_deref();
    let all: Vec<u64> = st
        .posmask
        .iter()
        .zip(&st.negmask)
        .map(|(a, b)| a | b)
        .collect();
    // Trace-level de-duplication: the smallest class per trace bitset.
    let mut seen: IdMap<Vec<u32>> = IdMap::default();
    let mut reps: Vec<u32> = Vec::new();
    for c in 0..st.nodes.len() as u32 {
        if st.sizes[c as usize] as usize + 2 > s {
            continue;
        }
        let tb = st.tb(c);
        let h = hash_words(tb);
        let e = seen.entry(h).or_default();
        if e.iter().any(|&o| st.tb(o) == tb) {
            continue;
        }
        e.push(c);
        reps.push(c);
    }
    let mut best: Option<(Formula, usize)> = None;
    for conj in [false, true] {
        if !cfg.ops.contains(if conj { Op::And } else { Op::Or }) {
            continue;
        }
        // Disjunction: cover `target` (positives) while including ≤ allowed of `avoid`.
        // Conjunction: the same on complemented sets with the roles swapped.
        let (target, avoid) = if conj {
            (&st.negmask, &st.posmask)
        } else {
            (&st.posmask, &st.negmask)
        };
        let mut parts: Vec<Part> = Vec::new();
        for &c in &reps {
            let tb = st.tb(c);
            let bits: Vec<u64> = if conj {
                tb.iter().zip(&all).map(|(t, a)| !t & a).collect()
            } else {
                tb.to_vec()
            };
            let bad = weighted_count(&and_words(&bits, avoid), wts);
            if bad <= allowed && weighted_count(&and_words(&bits, target), wts) > 0 {
                parts.push(Part {
                    class: c,
                    size: st.sizes[c as usize] as usize,
                    antecedent: false,
                    bits,
                });
            }
            if !conj && cfg.ops.contains(Op::Implies) {
                let nb: Vec<u64> = tb.iter().zip(&all).map(|(t, a)| !t & a).collect();
                let bad = weighted_count(&and_words(&nb, avoid), wts);
                if bad <= allowed && weighted_count(&and_words(&nb, target), wts) > 0 {
                    parts.push(Part {
                        class: c,
                        size: st.sizes[c as usize] as usize,
                        antecedent: true,
                        bits: nb,
                    });
                }
            }
        }
        parts.sort_by_key(|p| p.size);
        let target_total = weighted_count(target, wts);
        let mut chosen: Vec<usize> = Vec::new();
        let mut union = vec![0u64; tw];
        let mut steps = 0u64;
        if let Some((sel, e)) = dfs(
            &parts,
            0,
            &mut chosen,
            &mut union,
            s,
            cfg.cover_parts.clamp(2, 3),
            target,
            avoid,
            allowed,
            target_total,
            wts,
            deadline,
            &mut steps,
        ) {
            let f = build_cover(st, &parts, &sel, conj);
            if best.as_ref().is_none_or(|(_, be)| e < *be) {
                best = Some((f, e));
            }
        }
    }
    best
}

fn and_words(a: &[u64], b: &[u64]) -> Vec<u64> {
    a.iter().zip(b).map(|(x, y)| x & y).collect()
}

#[allow(clippy::too_many_arguments)]
fn dfs(
    parts: &[Part],
    from: usize,
    chosen: &mut Vec<usize>,
    union: &mut Vec<u64>,
    budget: usize,
    max_parts: usize,
    target: &[u64],
    avoid: &[u64],
    allowed: usize,
    target_total: usize,
    wts: Option<&[u32]>,
    deadline: Instant,
    steps: &mut u64,
) -> Option<(Vec<usize>, usize)> {
    let used: usize =
        chosen.iter().map(|&i| parts[i].size).sum::<usize>() + chosen.len().saturating_sub(1);
    if chosen.len() >= 2 {
        let covered = weighted_count(&and_words(union, target), wts);
        let bad = weighted_count(&and_words(union, avoid), wts);
        let e = (target_total - covered) + bad;
        if e <= allowed && used == budget {
            return Some((chosen.clone(), e));
        }
    }
    if chosen.len() >= max_parts {
        return None;
    }
    let antecedent_used = chosen.iter().any(|&i| parts[i].antecedent);
    for i in from..parts.len() {
        *steps += 1;
        if (*steps).is_multiple_of(4096) && Instant::now() >= deadline {
            return None;
        }
        let p = &parts[i];
        let extra = if chosen.is_empty() { 0 } else { 1 };
        if used + extra + p.size > budget {
            break; // parts are sorted by size
        }
        if p.antecedent && antecedent_used {
            continue;
        }
        // The last part must complete the budget exactly.
        if chosen.len() + 1 == max_parts && used + extra + p.size != budget {
            continue;
        }
        let newu: Vec<u64> = union.iter().zip(&p.bits).map(|(a, b)| a | b).collect();
        if weighted_count(&and_words(&newu, avoid), wts) > allowed {
            continue;
        }
        // Must add coverage.
        if newu == *union {
            continue;
        }
        let old = std::mem::replace(union, newu);
        chosen.push(i);
        let r = dfs(
            parts,
            i + 1,
            chosen,
            union,
            budget,
            max_parts,
            target,
            avoid,
            allowed,
            target_total,
            wts,
            deadline,
            steps,
        );
        chosen.pop();
        *union = old;
        if r.is_some() {
            return r;
        }
    }
    None
}

fn build_cover(st: &Store, parts: &[Part], sel: &[usize], conj: bool) -> Formula {
    let mut ante: Option<Formula> = None;
    let mut rest: Vec<Formula> = Vec::new();
    for &i in sel {
        let f = st.formula(st.nodes[parts[i].class as usize]);
        if parts[i].antecedent {
            ante = Some(f);
        } else {
            rest.push(f);
        }
    }
    let mut it = rest.into_iter();
    let body = it.next().map(|first| {
        it.fold(first, |acc, f| {
            if conj {
                Formula::and(acc, f)
            } else {
                Formula::or(acc, f)
            }
        })
    });
    match (ante, body) {
        (Some(a), Some(b)) => Formula::implies(a, b),
        (Some(a), None) => Formula::not(a),
        (None, Some(b)) => b,
        (None, None) => Formula::True,
    }
}
