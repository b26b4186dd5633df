//! The step's small pieces as plain loops over f32 slices: the first layer (its inner width is
//! the 9 observations), the last (6 actions) with the loss fused into its forward, the middle
//! layers' bias, ReLU and ReLU's backward with each part's bias sums, and Adam. As libtorch
//! ops they were about fifteen dispatches of 2 us or more each around three GEMMs; here each
//! is one pass over data that is still in cache.
//!
//! Every output element is computed by the same sequence of IEEE operations whatever the
//! vector width: reductions run along one element's own index in a fixed order (a dot product
//! keeps 16 partial sums and adds them as a fixed tree), and products are fused with
//! `mul_add`, which is exactly rounded everywhere (one instruction with FMA, libm without).
//! So each kernel is compiled for AVX-512, AVX2 + FMA and the x86-64 baseline, picked at run
//! time, and the bits do not depend on which one runs.

/// Lanes of the partial sums in a dot product: one AVX-512 register, two AVX2 ones.
const L: usize = 16;
/// Output elements a row kernel keeps in registers at once: eight registers' worth, which
/// leaves room for the broadcast input and the loads on either register file.
const fn row_block(v: usize) -> usize {
    8 * v
}

/// Defines `pub fn $name(args)`, which runs `$body` (an `#[inline(always)]` fn with the same
/// arguments) compiled for the best of AVX-512, AVX2 + FMA and the baseline this CPU has. The
/// body's last const parameter `V` is the build's f32 lanes per vector register (16, 8, 4), so
/// its register blocks fit the build's registers: a block sized for AVX-512's 32 registers
/// spills on AVX2's 16 (on a Zen 3, over a third of `outer_sum`'s samples were stack loads and stores).
macro_rules! multiversion {
    ($(#[$doc:meta])* pub fn $name:ident$(<const $k:ident: usize>)?($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? = $body:ident;) => {
        $(#[$doc])*
        pub fn $name$(<const $k: usize>)?($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f")]
                fn avx512$(<const $k: usize>)?($($arg: $ty),*) $(-> $ret)? {
                    $body::<$($k,)? 16>($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                fn avx2$(<const $k: usize>)?($($arg: $ty),*) $(-> $ret)? {
                    $body::<$($k,)? 8>($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU has AVX-512F (checked just above).
                    return unsafe { avx512$(::<$k>)?($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                    // SAFETY: the CPU has AVX2 and FMA (checked just above).
                    return unsafe { avx2$(::<$k>)?($($arg),*) };
                }
            }
            $body::<$($k,)? 4>($($arg),*)
        }
    };
}

/// Vector registers a build with `V` lanes has: AVX-512's 32, or AVX2's and SSE's 16.
const fn registers(v: usize) -> usize {
    if v >= 16 { 32 } else { 16 }
}

/// ReLU that keeps a NaN (so a diverging run still shows as NaN in its loss).
#[inline(always)]
fn relu(v: f32) -> f32 {
    if v < 0.0 { 0.0 } else { v }
}

/// ReLU's backward as libtorch's threshold_backward has it: the gradient `d`, or zero where
/// the activation `h` is not positive.
#[inline(always)]
fn relu_backward(d: f32, h: f32) -> f32 {
    if h <= 0.0 { 0.0 } else { d }
}

/// Runs `$block::<.., W>(.., j)` over columns [j, j + W) of a row of width `$n`, with `W` the
/// register block `$w` or 1 for the tail: each element gets the same operations either way. A
/// macro, not a closure: closures do not inherit the target features of the function they
/// are written in, and would run the baseline build.
macro_rules! in_blocks {
    ($n:expr, $w:ident, $block:ident::<$k:ident>($($arg:expr),*)) => {{
        let (n, mut j) = ($n, 0);
        while j + $w <= n {
            $block::<$k, $w>($($arg,)* j);
            j += $w;
        }
        while j < n {
            $block::<$k, 1>($($arg,)* j);
            j += 1;
        }
    }};
}

/// `in_blocks!` with the register block `$w`, a constant expression of the build's `V`: each
/// width it can take is its own monomorphised block, and the match folds away at compile time.
macro_rules! in_blocks_of {
    ($n:expr, $w:expr, $block:ident::<$k:ident>($($arg:expr),*)) => {{
        macro_rules! with {
            ($width:literal) => {{
                const W: usize = $width;
                in_blocks!($n, W, $block::<$k>($($arg),*))
            }};
        }
        match $w {
            128 => with!(128),
            64 => with!(64),
            32 => with!(32),
            16 => with!(16),
            8 => with!(8),
            _ => with!(4),
        }
    }};
}

/// Columns [j, j + W) of `a m`, a row of K values times `m` [K, n]: the sums over k in
/// order, in registers.
#[inline(always)]
fn row_times<const K: usize, const W: usize>(a: &[f32; K], m: &[f32], n: usize, j: usize) -> [f32; W] {
    let mut acc = [0f32; W];
    for (k, &a) in a.iter().enumerate() {
        let mr = &m[k * n + j..k * n + j + W];
        for c in 0..W {
            acc[c] = a.mul_add(mr[c], acc[c]);
        }
    }
    acc
}

/// `h = relu(x w^T + b)` for the first layer, with `wt` its weight as [K, n] (inputs by
/// outputs) and `x` [rows, K], `h` [rows, n].
#[inline(always)]
fn first_forward_block<const K: usize, const W: usize>(
    xr: &[f32; K],
    wt: &[f32],
    b: &[f32],
    hr: &mut [f32],
    j: usize,
) {
    let acc = row_times::<K, W>(xr, wt, b.len(), j);
    // Sub-slices first: indexing rows at j + c would keep a bounds check per element, and
    // the loop scalar.
    let (hb, bb) = (&mut hr[j..j + W], &b[j..j + W]);
    for c in 0..W {
        hb[c] = relu(acc[c] + bb[c]);
    }
}

multiversion! {
    /// The first layer forward: `h = relu(x wt + b)`, `x` [rows, K], `wt` [K, n], `h` [rows, n].
    pub fn first_forward<const K: usize>(x: &[f32], wt: &[f32], b: &[f32], h: &mut [f32]) = first_forward_body;
}

#[inline(always)]
fn first_forward_body<const K: usize, const V: usize>(x: &[f32], wt: &[f32], b: &[f32], h: &mut [f32]) {
    let n = b.len();
    assert!(wt.len() == K * n && x.len() * n == h.len() * K);
    for (xr, hr) in x.as_chunks::<K>().0.iter().zip(h.chunks_exact_mut(n)) {
        in_blocks_of!(n, row_block(V), first_forward_block::<K>(xr, wt, b, hr));
    }
}

/// A row's dot products with each of the O rows of `w` ([O, n]), all at once so the O sums
/// run side by side: 16 partial sums each, added as a fixed tree, then the tail.
#[inline(always)]
fn dots<const O: usize>(w: &[f32], hr: &[f32]) -> [f32; O] {
    let n = hr.len();
    let (hc, ht) = hr.as_chunks::<L>();
    let mut acc = [[0f32; L]; O];
    for (ci, hv) in hc.iter().enumerate() {
        for (o, acc) in acc.iter_mut().enumerate() {
            let at = o * n + ci * L;
            let wv: &[f32; L] = w[at..at + L].try_into().unwrap();
            for l in 0..L {
                acc[l] = hv[l].mul_add(wv[l], acc[l]);
            }
        }
    }
    let mut out = [0f32; O];
    for (o, acc) in acc.iter_mut().enumerate() {
        let mut width = L;
        while width > 1 {
            width /= 2;
            for l in 0..width {
                acc[l] += acc[l + width];
            }
        }
        let mut s = acc[0];
        for (i, h) in ht.iter().enumerate() {
            s = h.mul_add(w[o * n + hc.len() * L + i], s);
        }
        out[o] = s;
    }
    out
}

/// What the loss needs besides the layer: targets, per-output scale (the raw-space loss), and
/// the factor from an element's error to its gradient (2 / the minibatch's element count).
pub struct Loss<'a> {
    pub y: &'a [f32],
    pub scale: Option<&'a [f32]>,
    pub coef: f32,
}

multiversion! {
    /// The last layer forward and the MSE in one pass: `out = h w^T + b` ([rows, O], `w` [O, n],
    /// `h` [rows, n]); `d = (out - y) * scale`; returns the sum of `d^2` in row-major order and
    /// writes `g = d * scale * coef`, the output gradient, [rows, O].
    pub fn last_forward_loss<const O: usize>(
        h: &[f32],
        w: &[f32],
        b: &[f32],
        loss: &Loss,
        g: &mut [f32],
    ) -> f32 = last_forward_loss_body;
}

#[inline(always)]
fn last_forward_loss_body<const O: usize, const V: usize>(
    h: &[f32],
    w: &[f32],
    b: &[f32],
    loss: &Loss,
    g: &mut [f32],
) -> f32 {
    let n = w.len() / O;
    assert!(w.len() == O * n && b.len() == O && loss.y.len() == g.len() && h.len() * O == g.len() * n);
    let mut sq = 0f32;
    for ((hr, yr), gr) in h.chunks_exact(n).zip(loss.y.as_chunks::<O>().0).zip(g.as_chunks_mut::<O>().0) {
        let out = dots::<O>(w, hr);
        for o in 0..O {
            let mut d = (out[o] + b[o]) - yr[o];
            if let Some(s) = loss.scale {
                d *= s[o];
            }
            sq = d.mul_add(d, sq);
            if let Some(s) = loss.scale {
                d *= s[o];
            }
            gr[o] = d * loss.coef;
        }
    }
    sq
}

#[inline(always)]
fn last_backward_block<const O: usize, const W: usize>(
    gr: &[f32; O],
    w: &[f32],
    hr: &[f32],
    dr: &mut [f32],
    sums: &mut [f32],
    j: usize,
) {
    let acc = row_times::<O, W>(gr, w, hr.len(), j);
    let (hb, db, sb) = (&hr[j..j + W], &mut dr[j..j + W], &mut sums[j..j + W]);
    for c in 0..W {
        db[c] = relu_backward(acc[c], hb[c]);
        sb[c] += db[c];
    }
}

multiversion! {
    /// The gradient into the last layer's input, through the ReLU before it: `dh = (g w) * [h >
    /// 0]`, `g` [rows, O], `w` [O, n], `h` and `dh` [rows, n]; `sums` [n] gets dh's rows added
    /// (the layer's share of a bias gradient).
    pub fn last_backward<const O: usize>(g: &[f32], w: &[f32], h: &[f32], dh: &mut [f32], sums: &mut [f32]) = last_backward_body;
}

#[inline(always)]
fn last_backward_body<const O: usize, const V: usize>(
    g: &[f32],
    w: &[f32],
    h: &[f32],
    dh: &mut [f32],
    sums: &mut [f32],
) {
    let n = w.len() / O;
    assert!(w.len() == O * n && h.len() == dh.len() && g.len() * n == h.len() * O && sums.len() == n);
    sums.fill(0.0);
    for ((gr, hr), dr) in g.as_chunks::<O>().0.iter().zip(h.chunks_exact(n)).zip(dh.chunks_exact_mut(n)) {
        in_blocks_of!(n, row_block(V), last_backward_block::<O>(gr, w, hr, dr, sums));
    }
}

multiversion! {
    /// A middle layer's bias and ReLU after its GEMM: `h = relu(h + b)`, `h` [rows, n].
    pub fn bias_relu(h: &mut [f32], b: &[f32]) = bias_relu_body;
}

#[inline(always)]
fn bias_relu_body<const V: usize>(h: &mut [f32], b: &[f32]) {
    for hr in h.chunks_exact_mut(b.len()) {
        for (v, b) in hr.iter_mut().zip(b) {
            *v = relu(*v + b);
        }
    }
}

multiversion! {
    /// ReLU's backward after a middle layer's input-gradient GEMM, `dh = dh * [h > 0]`, and
    /// `sums` [n] = dh's rows added, `dh` and `h` [rows, n].
    pub fn relu_backward_sums(dh: &mut [f32], h: &[f32], sums: &mut [f32]) = relu_backward_sums_body;
}

#[inline(always)]
fn relu_backward_sums_body<const V: usize>(dh: &mut [f32], h: &[f32], sums: &mut [f32]) {
    assert!(dh.len() == h.len());
    sums.fill(0.0);
    for (dr, hr) in dh.chunks_exact_mut(sums.len()).zip(h.chunks_exact(sums.len())) {
        for ((d, h), s) in dr.iter_mut().zip(hr).zip(sums.iter_mut()) {
            // relu_backward(d, h), spelled so LLVM stores every element: the plain select of the
            // element it loaded became a masked store of the zeros (vmaskmovps), and 82% of
            // this loop's samples on a Zen 3 fell on it and the instruction after it.
            let keep = if *h <= 0.0 { 0f32 } else { 1.0 };
            let v = if keep == 0.0 { 0.0 } else { *d };
            *s += v;
            *d = v;
        }
    }
}

multiversion! {
    /// A bias gradient from the two parts' sums over their rows: `out = a + b`.
    pub fn add(a: &[f32], b: &[f32], out: &mut [f32]) = add_body;
}

#[inline(always)]
fn add_body<const V: usize>(a: &[f32], b: &[f32], out: &mut [f32]) {
    assert!(a.len() == out.len() && b.len() == out.len());
    for ((o, a), b) in out.iter_mut().zip(a).zip(b) {
        *o = a + b;
    }
}

/// Width of a weight-gradient block: the narrow width K x this many sums stay in registers,
/// two registers a row of K where that leaves four free, else one.
const fn outer_block_width(k: usize, v: usize) -> usize {
    if 2 * k + 4 <= registers(v) { 2 * v } else { v }
}

/// Columns [j, j + W) of `out[k] += narrow[r, k] * wide[r]` over every row, in row order.
#[inline(always)]
fn outer_block<const K: usize, const W: usize>(narrow: &[f32], wide: &[f32], out: &mut [f32], j: usize) {
    let n = out.len() / K;
    let mut acc = [[0f32; W]; K];
    for (a, wr) in narrow.as_chunks::<K>().0.iter().zip(wide.chunks_exact(n)) {
        let wr = &wr[j..j + W];
        for k in 0..K {
            for c in 0..W {
                acc[k][c] = a[k].mul_add(wr[c], acc[k][c]);
            }
        }
    }
    for k in 0..K {
        out[k * n + j..k * n + j + W].copy_from_slice(&acc[k]);
    }
}

multiversion! {
    /// A weight gradient over every row of the minibatch, `out = narrow^T wide` ([K, n] from
    /// `narrow` [rows, K] and `wide` [rows, n]): the first layer's `x^T dh`, the last's `g^T h`.
    pub fn outer_sum<const K: usize>(narrow: &[f32], wide: &[f32], out: &mut [f32]) = outer_sum_body;
}

#[inline(always)]
fn outer_sum_body<const K: usize, const V: usize>(narrow: &[f32], wide: &[f32], out: &mut [f32]) {
    let n = out.len() / K;
    assert!(out.len() == K * n && narrow.len() * n == wide.len() * K);
    in_blocks_of!(n, outer_block_width(K, V), outer_block::<K>(narrow, wide, out));
}

multiversion! {
    /// The rows of `x` ([rows, K]) added: the last layer's bias gradient.
    pub fn column_sums<const K: usize>(x: &[f32], out: &mut [f32]) = column_sums_body;
}

#[inline(always)]
fn column_sums_body<const K: usize, const V: usize>(x: &[f32], out: &mut [f32]) {
    assert!(out.len() == K);
    let mut total = [0f32; K];
    for r in x.as_chunks::<K>().0 {
        for k in 0..K {
            total[k] += r[k];
        }
    }
    out.copy_from_slice(&total);
}

/// One Adam step's coefficients: p -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps),
/// PyTorch's update, with the bias corrections folded into one divisor: sqrt(v) + eps * c2,
/// times k = -bc1 / (lr * c2) (`super::Adam::next`).
#[derive(Clone, Copy)]
pub struct AdamStep {
    pub w1: f32,
    pub w2: f32,
    pub eps: f32,
    pub k: f32,
}

multiversion! {
    /// Adam's element-wise update: PyTorch's formulas, with separate multiplies and adds (no
    /// FMA) as they were checked against nn::Adam; 16 lanes at a time with AVX-512.
    pub fn adam_update(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], s: AdamStep) = adam_update_body;
}

#[inline(always)]
fn adam_update_body<const V: usize>(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], s: AdamStep) {
    for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        // torch.lerp's formula for weights below one half.
        *m += s.w1 * (g - *m);
        *v += s.w2 * (g * g - *v);
        // sqrt(max(v, MIN_POSITIVE)) is within 1.1e-19 of sqrt(v), under half an ulp of
        // eps * c2 (>= 3.2e-10); the clamp keeps sqrt off zeros and subnormals (dead units'
        // moments), which take 10 to 30 times longer per element on these CPUs.
        let v_safe = if *v > f32::MIN_POSITIVE { *v } else { f32::MIN_POSITIVE };
        *p += *m / ((v_safe.sqrt() + s.eps) * s.k);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic values in [-1, 1), some exactly zero or negative (ReLU's edges).
    fn values(n: usize, seed: u32) -> Vec<f32> {
        (0..n as u32)
            .map(|i| {
                let x = (i.wrapping_mul(2654435761) ^ seed.wrapping_mul(40503)).rotate_left(7);
                if x.is_multiple_of(11) { 0.0 } else { (x % 2001) as f32 / 1000.0 - 1.0 }
            })
            .collect()
    }

    /// Each kernel against the same sums in f64: a layout or index slip shows as an error far
    /// above f32 rounding. Widths cover full register blocks and tails.
    #[test]
    fn kernels_compute_what_they_say() {
        const K: usize = 9;
        const O: usize = 6;
        for (rows, n) in [(5usize, 70usize), (3, 256), (1, 1)] {
            let (x, wt, b) = (values(rows * K, 1), values(K * n, 2), values(n, 3));
            let mut h = vec![0f32; rows * n];
            first_forward::<K>(&x, &wt, &b, &mut h);
            for r in 0..rows {
                for j in 0..n {
                    let v =
                        b[j] as f64 + (0..K).map(|k| x[r * K + k] as f64 * wt[k * n + j] as f64).sum::<f64>();
                    assert!((h[r * n + j] as f64 - v.max(0.0)).abs() < 1e-5, "first_forward {r},{j}");
                }
            }
            let (w, bo, y, s) = (values(O * n, 4), values(O, 5), values(rows * O, 6), values(O, 7));
            let mut g = vec![0f32; rows * O];
            let loss = Loss { y: &y, scale: Some(&s), coef: 0.5 };
            let sq = last_forward_loss::<O>(&h, &w, &bo, &loss, &mut g);
            let mut want_sq = 0f64;
            for r in 0..rows {
                for o in 0..O {
                    let out =
                        bo[o] as f64 + (0..n).map(|i| w[o * n + i] as f64 * h[r * n + i] as f64).sum::<f64>();
                    let d = (out - y[r * O + o] as f64) * s[o] as f64;
                    want_sq += d * d;
                    assert!((g[r * O + o] as f64 - d * s[o] as f64 * 0.5).abs() < 1e-4, "gradient {r},{o}");
                }
            }
            assert!(
                (sq as f64 - want_sq).abs() < 1e-4 * want_sq.max(1.0),
                "sum of squares {sq} vs {want_sq}"
            );
            let (mut dh, mut sums) = (vec![0f32; rows * n], vec![7f32; n]);
            last_backward::<O>(&g, &w, &h, &mut dh, &mut sums);
            for r in 0..rows {
                for j in 0..n {
                    let v = (0..O).map(|o| g[r * O + o] as f64 * w[o * n + j] as f64).sum::<f64>();
                    let want = if h[r * n + j] <= 0.0 { 0.0 } else { v };
                    assert!((dh[r * n + j] as f64 - want).abs() < 1e-5, "last_backward {r},{j}");
                }
            }
            let col = |m: &[f32], j: usize| (0..rows).map(|r| m[r * n + j] as f64).sum::<f64>();
            assert!((0..n).all(|j| (sums[j] as f64 - col(&dh, j)).abs() < 1e-5), "last_backward's sums");
            // A middle layer's epilogues, on h as its GEMM left it.
            let (raw, mut hb) = (values(rows * n, 20), values(rows * n, 20));
            bias_relu(&mut hb, &b);
            assert!((0..rows * n).all(|e| hb[e] == (raw[e] + b[e % n]).max(0.0)), "bias_relu");
            let (mut masked, mut msums) = (dh.clone(), vec![7f32; n]);
            relu_backward_sums(&mut masked, &raw, &mut msums);
            assert!(
                (0..rows * n).all(|e| masked[e] == if raw[e] <= 0.0 { 0.0 } else { dh[e] }),
                "relu_backward"
            );
            assert!((0..n).all(|j| (msums[j] as f64 - col(&masked, j)).abs() < 1e-5), "relu_backward's sums");
            let mut both = vec![0f32; n];
            add(&sums, &msums, &mut both);
            assert!((0..n).all(|j| both[j] == sums[j] + msums[j]), "add");
            let mut gw = vec![0f32; K * n];
            outer_sum::<K>(&x, &dh, &mut gw);
            for j in 0..n {
                for k in 0..K {
                    let v = (0..rows).map(|r| x[r * K + k] as f64 * dh[r * n + j] as f64).sum::<f64>();
                    assert!((gw[k * n + j] as f64 - v).abs() < 1e-5, "outer_sum {k},{j}");
                }
            }
            let mut cs = vec![0f32; O];
            column_sums::<O>(&g, &mut cs);
            for o in 0..O {
                let v = (0..rows).map(|r| g[r * O + o] as f64).sum::<f64>();
                assert!((cs[o] as f64 - v).abs() < 1e-5, "column_sums {o}");
            }
        }
    }

    /// The register blocks each build's vector width picks (so the builds this CPU lacks too)
    /// give the bits of the baseline's, for the kernels whose blocks depend on it.
    #[test]
    fn every_register_block_gives_the_same_bits() {
        const K: usize = 9;
        const O: usize = 6;
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let (rows, n) = (7, 200);
        let (x, wt, b) = (values(rows * K, 18), values(K * n, 19), values(n, 20));
        let (w, g) = (values(O * n, 21), values(rows * O, 22));
        let h = values(rows * n, 23);
        let run = |v: usize| {
            let (mut hf, mut dh, mut sums, mut gw, mut gl) = (
                vec![0f32; rows * n],
                vec![0f32; rows * n],
                vec![0f32; n],
                vec![0f32; K * n],
                vec![0f32; O * n],
            );
            match v {
                16 => {
                    first_forward_body::<K, 16>(&x, &wt, &b, &mut hf);
                    last_backward_body::<O, 16>(&g, &w, &h, &mut dh, &mut sums);
                    outer_sum_body::<K, 16>(&x, &h, &mut gw);
                    outer_sum_body::<O, 16>(&g, &h, &mut gl);
                }
                8 => {
                    first_forward_body::<K, 8>(&x, &wt, &b, &mut hf);
                    last_backward_body::<O, 8>(&g, &w, &h, &mut dh, &mut sums);
                    outer_sum_body::<K, 8>(&x, &h, &mut gw);
                    outer_sum_body::<O, 8>(&g, &h, &mut gl);
                }
                _ => {
                    first_forward_body::<K, 4>(&x, &wt, &b, &mut hf);
                    last_backward_body::<O, 4>(&g, &w, &h, &mut dh, &mut sums);
                    outer_sum_body::<K, 4>(&x, &h, &mut gw);
                    outer_sum_body::<O, 4>(&g, &h, &mut gl);
                }
            }
            [bits(&hf), bits(&dh), bits(&sums), bits(&gw), bits(&gl)]
        };
        let baseline = run(4);
        for v in [8, 16] {
            let names =
                ["first_forward", "last_backward", "last_backward's sums", "outer_sum K", "outer_sum O"];
            for ((name, a), b) in names.iter().zip(run(v)).zip(&baseline) {
                assert!(a == *b, "{name} with {v} lanes a register");
            }
        }
    }

    /// The build picked for this CPU gives the bits of the baseline build (the bodies called
    /// directly from this test, which has no target features), kernel by kernel.
    #[test]
    fn every_build_gives_the_same_bits() {
        const K: usize = 9;
        const O: usize = 6;
        let same = |a: &[f32], b: &[f32]| {
            a.len() == b.len() && a.iter().zip(b).all(|(p, q)| p.to_bits() == q.to_bits())
        };
        let (rows, n) = (7, 200);
        let (x, wt, b) = (values(rows * K, 8), values(K * n, 9), values(n, 10));
        let (mut h, mut h0) = (vec![0f32; rows * n], vec![0f32; rows * n]);
        first_forward::<K>(&x, &wt, &b, &mut h);
        first_forward_body::<K, 4>(&x, &wt, &b, &mut h0);
        assert!(same(&h, &h0), "first_forward");
        let (w, bo, y, s) = (values(O * n, 11), values(O, 12), values(rows * O, 13), values(O, 14));
        let loss = Loss { y: &y, scale: Some(&s), coef: 0.25 };
        let (mut g, mut g0) = (vec![0f32; rows * O], vec![0f32; rows * O]);
        let sq = last_forward_loss::<O>(&h, &w, &bo, &loss, &mut g);
        let sq0 = last_forward_loss_body::<O, 4>(&h, &w, &bo, &loss, &mut g0);
        assert!(same(&g, &g0) && sq.to_bits() == sq0.to_bits(), "last_forward_loss");
        let (mut dh, mut dh0, mut gb, mut gb0) =
            (vec![0f32; rows * n], vec![0f32; rows * n], vec![0f32; n], vec![0f32; n]);
        last_backward::<O>(&g, &w, &h, &mut dh, &mut gb);
        last_backward_body::<O, 4>(&g, &w, &h, &mut dh0, &mut gb0);
        assert!(same(&dh, &dh0) && same(&gb, &gb0), "last_backward");
        let (mut hb, mut hb0) = (dh.clone(), dh.clone());
        bias_relu(&mut hb, &b);
        bias_relu_body::<4>(&mut hb0, &b);
        assert!(same(&hb, &hb0), "bias_relu");
        let (mut s, mut s0) = (vec![0f32; n], vec![0f32; n]);
        relu_backward_sums(&mut hb, &h, &mut s);
        relu_backward_sums_body::<4>(&mut hb0, &h, &mut s0);
        assert!(same(&hb, &hb0) && same(&s, &s0), "relu_backward_sums");
        let (mut gw, mut gw0) = (vec![0f32; K * n], vec![0f32; K * n]);
        outer_sum::<K>(&x, &dh, &mut gw);
        outer_sum_body::<K, 4>(&x, &dh, &mut gw0);
        assert!(same(&gw, &gw0), "outer_sum");
        let (mut cs, mut cs0) = (vec![0f32; O], vec![0f32; O]);
        column_sums::<O>(&g, &mut cs);
        column_sums_body::<O, 4>(&g, &mut cs0);
        assert!(same(&cs, &cs0), "column_sums");
        let step = AdamStep { w1: 0.1, w2: 0.001, eps: 1e-8, k: -1000.0 };
        let (mut p, mut m, mut v) =
            (values(n, 15), values(n, 16), values(n, 17).iter().map(|a| a.abs()).collect::<Vec<_>>());
        let (mut p0, mut m0, mut v0) = (p.clone(), m.clone(), v.clone());
        adam_update(&mut p, &gb, &mut m, &mut v, step);
        adam_update_body::<4>(&mut p0, &gb, &mut m0, &mut v0, step);
        assert!(same(&p, &p0) && same(&m, &m0) && same(&v, &v0), "adam_update");
    }
}
