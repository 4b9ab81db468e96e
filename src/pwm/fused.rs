//! A fused GRU cell for CPU inference: the forecaster's hot loop.
//!
//! libtorch evaluates a GRU step as a matrix multiply followed by five to seven
//! element-wise kernels (add, sigmoid, multiply-add, tanh, lerp, dtype conversions),
//! each a full pass over `[M, B, 3H]` floats with a freshly allocated output. At
//! forecasting sizes (1000 samples × 384 gate columns) those passes, not the
//! multiply, dominate a step. [`FusedGru`] keeps only the recurrent multiply
//! `h W_hh` in libtorch (MKL for float32, oneDNN/AMX for bfloat16; `bmm` without bias
//! into a buffer allocated once — `baddbmm` would first copy the broadcast bias over
//! the whole output) and does everything else in one pass of plain Rust per sample
//! ([`gates`]): the narrow input projection `x W_ih + b_ih`
//! (`x` is `[ŝ, a]`, a dozen columns) into a row buffer that stays in L1, the two
//! biases, the gates, the in-place update of the hidden state and the bfloat16 copy
//! of it that the next step's multiply reads. Nothing is allocated per step.
//!
//! The gate pass uses the PyTorch GRU layout and equations (`r, z, n` column blocks;
//! `n = tanh(gi_n + r ∘ gh_n)`, `h' = n + z ∘ (h − n)`) with a branch-free `exp`
//! (Cody–Waite range reduction and a degree-7 Taylor polynomial, relative error
//! below 1e-6 over the whole float range) so the compiler vectorises the loop; a
//! run-time CPU check picks an AVX-512 or AVX2+FMA build of the same loop. A test
//! compares it against libtorch's cell.

use tch::{Kind, Tensor};

use super::nn::StackedGru;

const LOG2E: f32 = std::f32::consts::LOG2_E;
/// ln 2 split (Cephes) into a part with few mantissa bits (`n · LN2_HI` is exact)
/// and the remainder.
#[allow(clippy::excessive_precision)] // exact: 355/512
const LN2_HI: f32 = 0.693_359_375;
const LN2_LO: f32 = -2.121_944_4e-4;
/// 1.5 · 2²³: adding it rounds a float to an integer held in the low mantissa bits.
const ROUND_MAGIC: f32 = 12_582_912.0;

/// `exp(x)` without branches (vectorisable); `x` is clamped to `[−87, 88]`.
#[inline(always)]
fn exp_approx<const FMA: bool>(x: f32) -> f32 {
    let x = x.clamp(-87.0, 88.0);
    let t = madd::<FMA>(x, LOG2E, ROUND_MAGIC);
    let n = t - ROUND_MAGIC;
    let r = madd::<FMA>(-n, LN2_LO, madd::<FMA>(-n, LN2_HI, x));
    // exp(r) for |r| ≤ ln2/2: Taylor to degree 7 (truncation < 3e-9 relative).
    let p = 1.0 / 5040.0;
    let p = madd::<FMA>(p, r, 1.0 / 720.0);
    let p = madd::<FMA>(p, r, 1.0 / 120.0);
    let p = madd::<FMA>(p, r, 1.0 / 24.0);
    let p = madd::<FMA>(p, r, 1.0 / 6.0);
    let p = madd::<FMA>(p, r, 0.5);
    let p = madd::<FMA>(p, r, 1.0);
    let p = madd::<FMA>(p, r, 1.0);
    let k = t.to_bits().wrapping_sub(ROUND_MAGIC.to_bits()) as i32;
    p * f32::from_bits(((k + 127) << 23) as u32)
}

#[inline(always)]
fn sigmoid<const FMA: bool>(x: f32) -> f32 {
    1.0 / (1.0 + exp_approx::<FMA>(-x))
}

#[inline(always)]
fn tanh<const FMA: bool>(x: f32) -> f32 {
    1.0 - 2.0 / (1.0 + exp_approx::<FMA>(2.0 * x))
}

/// bfloat16 bits of `x`, rounded to nearest even (`x` finite).
#[inline(always)]
fn to_bf16(x: f32) -> u16 {
    let u = x.to_bits();
    (u.wrapping_add(0x7FFF + ((u >> 16) & 1)) >> 16) as u16
}

#[inline(always)]
fn from_bf16(b: u16) -> f32 {
    f32::from_bits((b as u32) << 16)
}

/// `a · b + c`, fused where the build has FMA.
#[inline(always)]
fn madd<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA { a.mul_add(b, c) } else { a * b + c }
}

/// Shapes of one fused pass.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Dims {
    /// Members `M` (rows are grouped by member: `rows_per_member` consecutive rows each).
    pub members: usize,
    /// Rows per member `B`.
    pub rows_per_member: usize,
    /// Input width `I` = columns of `x` + columns of `xa`.
    pub input: usize,
    /// Columns of `xa` (the second part of the input, e.g. the action).
    pub input_a: usize,
    /// Hidden size `H`.
    pub hidden: usize,
}

/// Borrowed operands of one fused pass (row-major; `P` is `&[G]` for the storage
/// `G` of the recurrent projections, or `()` before they are attached).
pub(crate) struct Operands<'a, P> {
    /// First part of the inputs `[M·B, I − I_a]` (e.g. the state).
    pub x: &'a [f32],
    /// Second part `[M·B, I_a]` (e.g. the action; may be empty).
    pub xa: &'a [f32],
    /// Input weights `[M, I, 3H]`.
    pub w_in: &'a [f32],
    /// Input biases `[M, 3H]`.
    pub b_in: &'a [f32],
    /// Recurrent projections without bias `[M·B, 3H]`.
    pub gh: P,
    /// Recurrent biases `[M, 3H]`.
    pub b_hh: &'a [f32],
    /// Optional output head: transposed weights `[M, S, H]` and bias `[M, S]`; with
    /// it the pass also writes `out = x[.., ..S] + b + h' W` (`[M·B, S]`).
    pub head: Option<(&'a [f32], &'a [f32])>,
}

impl<'a> Operands<'a, ()> {
    /// The same operands with the recurrent projections attached.
    fn with_gh<G>(&self, gh: &'a [G]) -> Operands<'a, &'a [G]> {
        Operands {
            x: self.x,
            xa: self.xa,
            w_in: self.w_in,
            b_in: self.b_in,
            gh,
            b_hh: self.b_hh,
            head: self.head,
        }
    }
}

/// `Σ a_j b_j` with 16 independent lanes (vectorisable, fixed summation order).
#[inline(always)]
fn dot<const FMA: bool>(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 16];
    let (ac, ar) = a.split_at(a.len() / 16 * 16);
    let (bc, br) = b.split_at(ac.len());
    for (x, y) in ac.chunks_exact(16).zip(bc.chunks_exact(16)) {
        for l in 0..16 {
            acc[l] = madd::<FMA>(x[l], y[l], acc[l]);
        }
    }
    let mut t = acc.iter().sum::<f32>();
    for (&x, &y) in ar.iter().zip(br) {
        t = madd::<FMA>(x, y, t);
    }
    t
}

/// Columns of the input projection kept in registers at a time.
const BLOCK: usize = 64;

/// `gi = b + x W` for one row (`W` `[I, 3H]` row-major), `BLOCK` columns at a time
/// accumulated in registers over all inputs, then stored once.
#[inline(always)]
fn project<const FMA: bool>(x: &[f32], xa: &[f32], w: &[f32], b: &[f32], gi: &mut [f32]) {
    let g3 = gi.len();
    let full = g3 / BLOCK * BLOCK;
    for j0 in (0..full).step_by(BLOCK) {
        let mut acc = [0f32; BLOCK];
        acc.copy_from_slice(&b[j0..j0 + BLOCK]);
        for (k, &xk) in x.iter().chain(xa).enumerate() {
            let wk = &w[k * g3 + j0..k * g3 + j0 + BLOCK];
            for (a, &wv) in acc.iter_mut().zip(wk) {
                *a = madd::<FMA>(xk, wv, *a);
            }
        }
        gi[j0..j0 + BLOCK].copy_from_slice(&acc);
    }
    // Then 16 columns at a time (one register), then a scalar tail.
    let full16 = full + (g3 - full) / 16 * 16;
    for j0 in (full..full16).step_by(16) {
        let mut acc = [0f32; 16];
        acc.copy_from_slice(&b[j0..j0 + 16]);
        for (k, &xk) in x.iter().chain(xa).enumerate() {
            let wk = &w[k * g3 + j0..k * g3 + j0 + 16];
            for (a, &wv) in acc.iter_mut().zip(wk) {
                *a = madd::<FMA>(xk, wv, *a);
            }
        }
        gi[j0..j0 + 16].copy_from_slice(&acc);
    }
    if full16 < g3 {
        gi[full16..].copy_from_slice(&b[full16..]);
        for (k, &xk) in x.iter().chain(xa).enumerate() {
            let wk = &w[k * g3 + full16..(k + 1) * g3];
            for (g, &wv) in gi[full16..].iter_mut().zip(wk) {
                *g = madd::<FMA>(xk, wv, *g);
            }
        }
    }
}

#[inline(always)]
fn gates_body<G: Load, const FMA: bool>(
    d: Dims,
    o: &Operands<'_, &[G]>,
    h: &mut [f32],
    mut hb: Option<&mut [u16]>,
    mut out: Option<&mut [f32]>,
    gi: &mut [f32],
) {
    let (n_h, n_i) = (d.hidden, d.input);
    let n_x = n_i - d.input_a;
    let g3 = 3 * n_h;
    for m in 0..d.members {
        let w_m = &o.w_in[m * n_i * g3..(m + 1) * n_i * g3];
        let bi = &o.b_in[m * g3..(m + 1) * g3];
        let bh = &o.b_hh[m * g3..(m + 1) * g3];
        let (bh_rz, bh_n) = bh.split_at(2 * n_h);
        for r in 0..d.rows_per_member {
            let row = m * d.rows_per_member + r;
            let x = &o.x[row * n_x..(row + 1) * n_x];
            let xa = &o.xa[row * d.input_a..(row + 1) * d.input_a];
            project::<FMA>(x, xa, w_m, bi, gi);
            let gh = &o.gh[row * g3..(row + 1) * g3];
            let (gh_rz, gh_n) = gh.split_at(2 * n_h);
            // r, z pre-activations: gi + gh + b_hh, then the sigmoid, in place in `gi`.
            let (gi_rz, gi_n) = gi.split_at_mut(2 * n_h);
            for ((g, &u), &b) in gi_rz.iter_mut().zip(gh_rz).zip(bh_rz) {
                *g = sigmoid::<FMA>(*g + u.load() + b);
            }
            let (gi_r, gi_z) = gi_rz.split_at(n_h);
            let hr = &mut h[row * n_h..(row + 1) * n_h];
            for ((((hj, &r), &z), &u), (&b, &i)) in hr
                .iter_mut()
                .zip(gi_r)
                .zip(gi_z)
                .zip(gh_n)
                .zip(bh_n.iter().zip(gi_n.iter()))
            {
                let n = tanh::<FMA>(madd::<FMA>(r, u.load() + b, i));
                *hj = madd::<FMA>(z, *hj - n, n);
            }
            if let Some(hb) = hb.as_deref_mut() {
                for (b, &v) in hb[row * n_h..(row + 1) * n_h].iter_mut().zip(hr.iter()) {
                    *b = to_bf16(v);
                }
            }
            if let (Some(out), Some((w_t, b_o))) = (out.as_deref_mut(), o.head) {
                let n_s = b_o.len() / d.members;
                let w_m = &w_t[m * n_s * n_h..(m + 1) * n_s * n_h];
                let b_m = &b_o[m * n_s..(m + 1) * n_s];
                let orow = &mut out[row * n_s..(row + 1) * n_s];
                for (si, ((y, &b), w)) in orow
                    .iter_mut()
                    .zip(b_m)
                    .zip(w_m.chunks_exact(n_h))
                    .enumerate()
                {
                    *y = x[si] + b + dot::<FMA>(hr, w);
                }
            }
        }
    }
}

fn check<G>(
    d: Dims,
    o: &Operands<'_, &[G]>,
    h: &[f32],
    hb: &Option<&mut [u16]>,
    out: &Option<&mut [f32]>,
) {
    let rows = d.members * d.rows_per_member;
    let g3 = 3 * d.hidden;
    assert!(d.hidden > 0, "hidden size");
    assert!(d.input_a <= d.input, "input split");
    assert_eq!(o.x.len(), rows * (d.input - d.input_a), "x size");
    assert_eq!(o.xa.len(), rows * d.input_a, "xa size");
    assert_eq!(o.w_in.len(), d.members * d.input * g3, "w_in size");
    assert_eq!(o.b_in.len(), d.members * g3, "b_in size");
    assert_eq!(o.b_hh.len(), d.members * g3, "b_hh size");
    assert_eq!(o.gh.len(), rows * g3, "gh size");
    assert_eq!(h.len(), rows * d.hidden, "h size");
    if let Some(hb) = hb {
        assert_eq!(hb.len(), h.len(), "bf16 state size");
    }
    assert_eq!(
        out.is_some(),
        o.head.is_some(),
        "head and output go together"
    );
    if let (Some(out), Some((w_t, b))) = (out, o.head) {
        let n_s = b.len() / d.members;
        assert!(
            n_s <= d.input - d.input_a,
            "the state is the first columns of x"
        );
        assert_eq!(b.len(), d.members * n_s, "head bias size");
        assert_eq!(w_t.len(), d.members * n_s * d.hidden, "head weight size");
        assert_eq!(out.len(), rows * n_s, "output size");
    }
}

/// How a stored recurrent projection reads as float32.
pub(crate) trait Load: Copy {
    /// The value as float32.
    fn load(self) -> f32;
}

impl Load for f32 {
    #[inline(always)]
    fn load(self) -> f32 {
        self
    }
}

/// bfloat16 bits.
impl Load for u16 {
    #[inline(always)]
    fn load(self) -> f32 {
        from_bf16(self)
    }
}

/// The widest vector extension of this CPU that the passes are built for.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Isa {
    Avx512,
    Avx2,
    Portable,
}

/// Detected once per process.
fn isa() -> Isa {
    static ISA: std::sync::OnceLock<Isa> = std::sync::OnceLock::new();
    *ISA.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f")
                && std::is_x86_feature_detected!("avx512bw")
                && std::is_x86_feature_detected!("avx512vl")
            {
                return Isa::Avx512;
            }
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                return Isa::Avx2;
            }
        }
        Isa::Portable
    })
}

/// Calls `$body::<…, FMA>(args)` compiled for AVX-512, for AVX2+FMA or portably,
/// whichever [`isa`] says this CPU runs (the same source, vectorised by the compiler
/// for each target).
macro_rules! multiversion {
    ($body:ident::<$($g:ident: $bound:path),*>($($arg:ident: $ty:ty),*)) => {{
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "avx512f,avx512bw,avx512vl,avx2,fma")]
            fn avx512<$($g: $bound),*>($($arg: $ty),*) {
                $body::<$($g,)* true>($($arg),*)
            }
            #[target_feature(enable = "avx2,fma")]
            fn avx2<$($g: $bound),*>($($arg: $ty),*) {
                $body::<$($g,)* true>($($arg),*)
            }
            match isa() {
                // SAFETY: `isa()` checked that the CPU has the features each
                // function was compiled for.
                Isa::Avx512 => return unsafe { avx512::<$($g),*>($($arg),*) },
                Isa::Avx2 => return unsafe { avx2::<$($g),*>($($arg),*) },
                Isa::Portable => {}
            }
        }
        $body::<$($g,)* false>($($arg),*)
    }};
}

/// The fused GRU pass: updates `h` `[M·B, H]` in place (and writes its bfloat16 copy
/// to `hb`, and the head's output to `out`); `gi` is a scratch row of `3H`; `G` is the
/// storage of the recurrent projections (`f32`, or `u16` bfloat16 bits). Panics if
/// the lengths disagree (a programming error, not user input).
pub(crate) fn gates<G: Load>(
    d: Dims,
    o: &Operands<'_, &[G]>,
    h: &mut [f32],
    hb: Option<&mut [u16]>,
    out: Option<&mut [f32]>,
    gi: &mut [f32],
) {
    check(d, o, h, &hb, &out);
    assert_eq!(gi.len(), 3 * d.hidden, "scratch size");
    multiversion!(gates_body::<G: Load>(
        d: Dims,
        o: &Operands<'_, &[G]>,
        h: &mut [f32],
        hb: Option<&mut [u16]>,
        out: Option<&mut [f32]>,
        gi: &mut [f32]
    ))
}

/// Weights of the VAE's generative head for [`vae_residual`] (float32, row-major):
/// `y = tanh([h, z] W1 + b1)`, `[μ, log σ²] = y W2 + b2` (μ already in state units).
pub(crate) struct VaeHead {
    w1: Tensor,
    b1: Tensor,
    w2: Tensor,
    b2: Tensor,
    /// Unpadded output width `2S` (`w2`, `b2` are zero-padded to a multiple of 16).
    n_out: usize,
    /// Clamp range of the log-variance.
    lv: (f32, f32),
}

impl VaeHead {
    /// From single-member stacked layers `W1` `[1, H+L, H1]`, `b1` `[1, 1, H1]`, `W2`
    /// `[1, H1, 2S]`, `b2` `[1, 1, 2S]` and the log-variance clamp.
    pub fn new(w1: &Tensor, b1: &Tensor, w2: &Tensor, b2: &Tensor, lv: (f64, f64)) -> Self {
        let f = |t: &Tensor| t.detach().to_kind(Kind::Float).contiguous();
        // Output columns padded with zeros to a multiple of 16 (whole registers).
        let o = w2.size()[2];
        let pad = (16 - o % 16) % 16;
        let padded = |t: &Tensor| {
            let t = f(t);
            if pad == 0 {
                return t;
            }
            let mut sz = t.size();
            *sz.last_mut().unwrap_or(&mut 0) = pad;
            Tensor::cat(&[t, Tensor::zeros(sz, (Kind::Float, tch::Device::Cpu))], -1).contiguous()
        };
        Self {
            w1: f(w1),
            b1: f(b1),
            w2: padded(w2),
            b2: padded(b2),
            n_out: o as usize,
            lv: (lv.0 as f32, lv.1 as f32),
        }
    }

    /// `next += μ + exp(½ clamp(log σ²)) ∘ ε` for every row, from the decoder state
    /// `h` `[N, H]`, latents `z` `[N, L]` and scaled noise `eps` `[N, S]`; `next`
    /// `[N, S]` contiguous float32 (e.g. a slice of the trajectory tensor).
    pub fn add_residual(&self, h: &Tensor, z: &Tensor, eps: &Tensor, next: &mut Tensor) {
        let c = |t: &Tensor| t.to_kind(Kind::Float).contiguous();
        let (h, z, eps) = (c(h), c(z), c(eps));
        let n_s = eps.size().last().copied().unwrap_or(0) as usize;
        let n_h1 = self.b1.numel();
        let rows = next.numel() / n_s.max(1);
        assert_eq!(self.n_out, 2 * n_s, "head output");
        let n_o = self.b2.numel();
        assert_eq!(eps.numel(), rows * n_s, "noise size");
        // SAFETY: `next` is a distinct contiguous float32 tensor the caller lends
        // mutably; every other operand is a separate tensor, only read.
        unsafe {
            let out: &mut [f32] = slice_mut(next, Kind::Float);
            let (hs, zs, es) = (
                slice(&h, Kind::Float),
                slice(&z, Kind::Float),
                slice(&eps, Kind::Float),
            );
            let w = (
                slice(&self.w1, Kind::Float),
                slice(&self.b1, Kind::Float),
                slice(&self.w2, Kind::Float),
                slice(&self.b2, Kind::Float),
            );
            let n_in = hs.len() / rows.max(1);
            let n_z = zs.len() / rows.max(1);
            assert_eq!(w.0.len(), (n_in + n_z) * n_h1, "W1 size");
            assert_eq!(w.2.len(), n_h1 * n_o, "W2 size");
            let d = VaeDims {
                rows,
                n_in,
                n_z,
                n_h1,
                n_s,
                n_o,
                lv: self.lv,
            };
            vae_residual(d, (hs, zs, es), w, out);
        }
    }
}

#[derive(Clone, Copy)]
struct VaeDims {
    rows: usize,
    n_in: usize,
    n_z: usize,
    n_h1: usize,
    n_s: usize,
    /// Padded output width (≥ 2S).
    n_o: usize,
    lv: (f32, f32),
}

type VaeIn<'a> = (&'a [f32], &'a [f32], &'a [f32]);
type VaeW<'a> = (&'a [f32], &'a [f32], &'a [f32], &'a [f32]);

#[inline(always)]
fn vae_body<const FMA: bool>(d: VaeDims, x: VaeIn<'_>, w: VaeW<'_>, out: &mut [f32]) {
    let (hs, zs, es) = x;
    let (w1, b1, w2, b2) = w;
    let mut y = vec![0f32; d.n_h1];
    let mut o = vec![0f32; d.n_o];
    for r in 0..d.rows {
        let h = &hs[r * d.n_in..(r + 1) * d.n_in];
        let z = &zs[r * d.n_z..(r + 1) * d.n_z];
        project::<FMA>(h, z, w1, b1, &mut y);
        for v in y.iter_mut() {
            *v = tanh::<FMA>(*v);
        }
        project::<FMA>(&y, &[], w2, b2, &mut o);
        let (mu, lv) = o[..2 * d.n_s].split_at(d.n_s);
        let e = &es[r * d.n_s..(r + 1) * d.n_s];
        for (((y, &m), &l), &e) in out[r * d.n_s..(r + 1) * d.n_s]
            .iter_mut()
            .zip(mu)
            .zip(lv)
            .zip(e)
        {
            *y += madd::<FMA>(exp_approx::<FMA>(0.5 * l.clamp(d.lv.0, d.lv.1)), e, m);
        }
    }
}

/// The VAE residual pass (see [`VaeHead::add_residual`]).
fn vae_residual(d: VaeDims, x: VaeIn<'_>, w: VaeW<'_>, out: &mut [f32]) {
    multiversion!(vae_body::<>(d: VaeDims, x: VaeIn<'_>, w: VaeW<'_>, out: &mut [f32]))
}

/// A contiguous CPU tensor of `kind` viewed as a mutable slice.
///
/// # Safety
/// The tensor must own its storage exclusively for the slice's lifetime (no other
/// tensor or slice aliases it) and `T` must match `kind`.
unsafe fn slice_mut<T>(t: &mut Tensor, kind: Kind) -> &mut [T] {
    assert!(t.kind() == kind && t.is_contiguous() && t.device() == tch::Device::Cpu);
    let n = t.numel();
    // SAFETY: contiguous CPU storage of `n` elements of `T` (checked above); exclusivity
    // is the caller's promise.
    unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut T, n) }
}

/// Immutable variant of [`slice_mut`].
///
/// # Safety
/// As [`slice_mut`], except that shared (read-only) aliases are allowed.
unsafe fn slice<T>(t: &Tensor, kind: Kind) -> &[T] {
    assert!(t.kind() == kind && t.is_contiguous() && t.device() == tch::Device::Cpu);
    let n = t.numel();
    // SAFETY: as above.
    unsafe { std::slice::from_raw_parts(t.data_ptr() as *const T, n) }
}

/// Weights of a stacked GRU prepared for [`FusedGru`]: `[M, I, 3H]` input weights,
/// `[M, H, 3H]` recurrent weights (and their bfloat16 copy), `[M, 3H]` biases.
pub(crate) struct FusedWeights {
    w_in: Tensor,
    w_hh: Tensor,
    b_hh: Tensor,
    w_hh_bf: Option<Tensor>,
    /// Output head: transposed weights `[M, S, H]`, bias `[M, S]`.
    head: Option<(Tensor, Tensor)>,
    members: i64,
    input: i64,
    hidden: i64,
}

impl FusedWeights {
    /// From input weights `w_in` `[M, I, 3H]` (e.g. with the input standardisation
    /// folded in) and a stacked GRU's recurrent weights; `bf16` also keeps a bfloat16
    /// copy of `W_hh`.
    pub fn new(w_in: &Tensor, g: &StackedGru, bf16: bool) -> Self {
        let f = |t: &Tensor| t.detach().to_kind(Kind::Float).contiguous();
        let w_hh = f(&g.w_hh);
        let s = w_in.size();
        Self {
            w_in: f(w_in),
            b_hh: f(&g.b_hh).view([s[0], 3 * g.hidden]),
            w_hh_bf: bf16.then(|| w_hh.to_kind(Kind::BFloat16)),
            w_hh,
            head: None,
            members: s[0],
            input: s[1],
            hidden: g.hidden,
        }
    }
}

impl FusedWeights {
    /// Adds an output head `y = x[.., ..S] + b + h' W` (`W` `[M, H, S]`, `b`
    /// `[M, 1, S]`), evaluated in the same pass by [`FusedGru::step_with_head`]: the
    /// ensemble's `ŝ_{t+1} = ŝ_t + Δ̂` with the de-normalisation folded into `W`, `b`.
    pub fn with_head(mut self, w: &Tensor, b: &Tensor) -> Self {
        let s = w.size();
        let w_t = w.detach().to_kind(Kind::Float).transpose(1, 2).contiguous();
        let b = b
            .detach()
            .to_kind(Kind::Float)
            .contiguous()
            .view([s[0], s[2]]);
        assert!(s[0] == self.members && s[1] == self.hidden && s[2] <= self.input);
        self.head = Some((w_t, b));
        self
    }
}

/// The recurrent state of `M × B` GRU cells with the buffers of one step.
pub(crate) struct FusedGru {
    /// Hidden state `[M, B, H]` float32 (updated in place by [`Self::step`]).
    pub h: Tensor,
    /// bfloat16 copy of `h` when the recurrent multiply runs in bfloat16.
    h_bf: Option<Tensor>,
    /// Recurrent projection `[M, B, 3H]` without bias (float32 or bfloat16).
    gh: Tensor,
    /// Input bias `[M, 3H]`.
    b_in: Tensor,
    scratch: Vec<f32>,
    dims: Dims,
}

impl FusedGru {
    /// Starts from hidden state `h0` `[M, B, H]` (copied) with input bias `b_in`
    /// `[M, 1, 3H]` (e.g. with a constant task folded in); the inputs come in two parts,
    /// the second `input_a` columns wide (see [`Self::step`]); `bf16` selects the bfloat16
    /// recurrent multiply (needs [`FusedWeights`] built with `bf16`).
    pub fn new(w: &FusedWeights, b_in: &Tensor, h0: &Tensor, input_a: i64, bf16: bool) -> Self {
        let bf16 = bf16 && w.w_hh_bf.is_some();
        let h = h0.to_kind(Kind::Float).contiguous().copy();
        let s = h.size();
        assert!(
            s.len() == 3 && s[0] == w.members && s[2] == w.hidden,
            "h0 shape"
        );
        let gh_kind = if bf16 { Kind::BFloat16 } else { Kind::Float };
        let gh = Tensor::empty([s[0], s[1], 3 * w.hidden], (gh_kind, tch::Device::Cpu));
        let h_bf = bf16.then(|| h.to_kind(Kind::BFloat16).contiguous());
        Self {
            h,
            h_bf,
            gh,
            b_in: b_in
                .detach()
                .to_kind(Kind::Float)
                .contiguous()
                .view([s[0], 3 * w.hidden]),
            scratch: vec![0.0; 3 * w.hidden as usize],
            dims: Dims {
                members: s[0] as usize,
                rows_per_member: s[1] as usize,
                input: w.input as usize,
                input_a: input_a.clamp(0, w.input) as usize,
                hidden: w.hidden as usize,
            },
        }
    }

    /// One step on inputs `[x, xa]` (`x` `[M, B, I − I_a]`, `xa` `[M, B, I_a]`, the
    /// split given to [`Self::new`]); afterwards [`Self::h`] holds the new state.
    pub fn step(&mut self, w: &FusedWeights, x: &Tensor, xa: &Tensor) {
        self.run(w, x, xa, None);
    }

    /// [`Self::step`] that also evaluates the head of [`FusedWeights::with_head`] on the
    /// new state, `out = x[.., ..S] + b + h' W`, written into `out` `[M, B, S]` (a
    /// contiguous float32 tensor, e.g. one step's slice of a preallocated trajectory
    /// tensor; it must not overlap `x` or `xa`). Panics if the weights have no head.
    pub fn step_with_head(&mut self, w: &FusedWeights, x: &Tensor, xa: &Tensor, out: &mut Tensor) {
        assert!(w.head.is_some(), "FusedWeights::with_head");
        self.run(w, x, xa, Some(out));
    }

    fn run(&mut self, w: &FusedWeights, x: &Tensor, xa: &Tensor, out: Option<&mut Tensor>) {
        let x = x.to_kind(Kind::Float).contiguous();
        let xa = xa.to_kind(Kind::Float).contiguous();
        let rows = (self.dims.members * self.dims.rows_per_member) as i64;
        assert_eq!(
            x.numel() as i64,
            rows * (self.dims.input - self.dims.input_a) as i64
        );
        assert_eq!(xa.numel() as i64, rows * self.dims.input_a as i64);
        match (&self.h_bf, &w.w_hh_bf) {
            (Some(hb), Some(wb)) => {
                let _ = hb.bmm_out(&self.gh, wb);
            }
            _ => {
                let _ = self.h.bmm_out(&self.gh, &w.w_hh);
            }
        }
        // SAFETY: `h`, `gh` and `h_bf` are buffers this struct allocated and owns, and
        // `out` is a fresh tensor; no other tensor shares their storage (`h` is only lent
        // out by reference between steps). `x` and the weights are distinct tensors,
        // only read.
        unsafe {
            let h: &mut [f32] = slice_mut(&mut self.h, Kind::Float);
            let hb: Option<&mut [u16]> = match &mut self.h_bf {
                Some(t) => Some(slice_mut(t, Kind::BFloat16)),
                None => None,
            };
            let out: Option<&mut [f32]> = match out {
                Some(t) => Some(slice_mut(t, Kind::Float)),
                None => None,
            };
            let head = match (&w.head, &out) {
                (Some((wt, b)), Some(_)) => Some((slice(wt, Kind::Float), slice(b, Kind::Float))),
                _ => None,
            };
            let o = Operands {
                x: slice(&x, Kind::Float),
                xa: slice(&xa, Kind::Float),
                w_in: slice(&w.w_in, Kind::Float),
                b_in: slice(&self.b_in, Kind::Float),
                gh: (),
                b_hh: slice(&w.b_hh, Kind::Float),
                head,
            };
            if hb.is_some() {
                let gh: &[u16] = slice(&self.gh, Kind::BFloat16);
                gates(self.dims, &o.with_gh(gh), h, hb, out, &mut self.scratch);
            } else {
                let gh: &[f32] = slice(&self.gh, Kind::Float);
                gates(self.dims, &o.with_gh(gh), h, None, out, &mut self.scratch);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_approx_is_accurate_over_the_range() {
        let mut worst = 0f64;
        let mut x = -87.0f32;
        while x < 88.0 {
            let e = exp_approx::<false>(x) as f64;
            let want = (x as f64).exp();
            worst = worst.max(((e - want) / want).abs());
            x += 0.0137;
        }
        assert!(worst < 1e-6, "worst relative error {worst}");
        assert!(exp_approx::<true>(-1000.0) > 0.0 && exp_approx::<true>(-1000.0) < 1e-37);
        assert!(exp_approx::<false>(1000.0).is_finite());
        assert!((tanh::<true>(0.3) - 0.3f32.tanh()).abs() < 1e-6);
        assert!((sigmoid::<false>(-4.0) - 1.0 / (1.0 + 4f32.exp())).abs() < 1e-7);
    }

    #[test]
    fn bf16_rounds_to_nearest() {
        assert_eq!(from_bf16(to_bf16(1.0)), 1.0);
        assert_eq!(from_bf16(to_bf16(-0.5)), -0.5);
        let x = 0.123_456_f32;
        assert!((from_bf16(to_bf16(x)) - x).abs() <= x * 2f32.powi(-8));
    }

    /// The fused cell against libtorch's (the training cell), float32 and bfloat16.
    #[test]
    fn fused_cell_matches_the_libtorch_cell() {
        let vs = tch::nn::VarStore::new(tch::Device::Cpu);
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(3);
        let (m, b, i, hd) = (3, 37, 7, 24);
        let g = StackedGru::new(vs.root(), &mut rng, m, i, hd);
        tch::manual_seed(1);
        let x = Tensor::randn([m, b, i], (Kind::Float, tch::Device::Cpu));
        let h0 = Tensor::randn([m, b, hd], (Kind::Float, tch::Device::Cpu)).tanh();
        tch::no_grad(|| {
            let gi = g.input_proj(&x);
            let want = g.cell(&gi, &h0);
            for bf16 in [false, true] {
                let w = FusedWeights::new(&g.w_ih, &g, bf16);
                let mut f = FusedGru::new(&w, &g.b_ih, &h0, 2, bf16);
                let (x1, x2) = (x.narrow(2, 0, i - 2), x.narrow(2, i - 2, 2));
                f.step(&w, &x1, &x2);
                let err = (&f.h - &want).abs().max().double_value(&[]);
                let tol = if bf16 { 2e-2 } else { 1e-5 };
                assert!(err < tol, "bf16={bf16}: max error {err}");
                // Two more steps keep working on the in-place buffers.
                let want2 = g.cell(&gi, &g.cell(&gi, &want));
                f.step(&w, &x1, &x2);
                f.step(&w, &x1, &x2);
                let err2 = (&f.h - &want2).abs().max().double_value(&[]);
                assert!(err2 < 2.0 * tol, "bf16={bf16}: step 3 max error {err2}");
                // The head: y = x[.., ..S] + b + h' W.
                let n_s = 4;
                let wo = Tensor::randn([m, hd, n_s], (Kind::Float, tch::Device::Cpu)) * 0.1;
                let bo = Tensor::randn([m, 1, n_s], (Kind::Float, tch::Device::Cpu));
                let wh = FusedWeights::new(&g.w_ih, &g, bf16).with_head(&wo, &bo);
                let mut fh = FusedGru::new(&wh, &g.b_ih, &h0, 2, bf16);
                let mut y = Tensor::zeros([m, b, n_s], (Kind::Float, tch::Device::Cpu));
                fh.step_with_head(&wh, &x1, &x2, &mut y);
                let want_y = (x.narrow(2, 0, n_s) + &bo).baddbmm(&fh.h, &wo, 1.0, 1.0);
                let err_y = (&y - &want_y).abs().max().double_value(&[]);
                assert!(err_y < 1e-4, "bf16={bf16}: head max error {err_y}");
            }
        });
    }

    /// The fused VAE residual against the libtorch layers it replaces.
    #[test]
    fn vae_residual_matches_libtorch() {
        tch::manual_seed(4);
        let fl = (Kind::Float, tch::Device::Cpu);
        let (n, hv, l, h1, ns) = (29, 16, 3, 12, 5);
        let w1 = Tensor::randn([1, hv + l, h1], fl) * 0.3;
        let b1 = Tensor::randn([1, 1, h1], fl) * 0.1;
        let w2 = Tensor::randn([1, h1, 2 * ns], fl) * 0.3;
        let b2 = Tensor::randn([1, 1, 2 * ns], fl) * 0.1;
        let h = Tensor::randn([1, n, hv], fl).tanh();
        let z = Tensor::randn([1, n, l], fl);
        let eps = Tensor::randn([1, n, ns], fl) * 0.05;
        let base = Tensor::randn([1, n, ns], fl);
        let head = VaeHead::new(&w1, &b1, &w2, &b2, (-4.0, 1.0));
        let mut got = base.copy();
        head.add_residual(&h, &z, &eps, &mut got);
        let y = b1
            .baddbmm(&Tensor::cat(&[&h, &z], -1), &w1, 1.0, 1.0)
            .tanh();
        let o = b2.baddbmm(&y, &w2, 1.0, 1.0);
        let o = o.split_with_sizes([ns, ns], 2);
        let want = &base + &o[0] + (o[1].clamp(-4.0, 1.0) * 0.5).exp() * &eps;
        let err = (&got - &want).abs().max().double_value(&[]);
        assert!(err < 1e-5, "max error {err}");
    }
}
