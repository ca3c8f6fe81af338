//! The filter-side surrogate step in plain Rust: [`SurrogateStep`].
//!
//! The trained weights and the normalization are exported once from burn; the normalization is
//! folded into the first layer and the head so the step takes and returns physical units
//! (m, rad). No burn type appears here, the type is `Clone + Send + Sync`, and
//! [`SurrogateStep::step_into`] allocates nothing.
//!
//! The arithmetic is the type parameter `T` ([`Real`]: `f32` or `f64`) of the step and of its
//! scratch buffers, so a scratch of one precision handed to a step of the other is a type error:
//! `f32` (the default) for the filters' step and exact Jacobian, about twice as fast as `f64`
//! here (more lanes per vector) and as close to burn's own `f32` forward; `f64` for
//! finite-difference Jacobians, which need the outputs' rounding error far below the difference
//! step (FD in `f32` is good to ~1e-3 only).
//!
//! The exact Jacobian is forward-mode differentiation through the cell: the filter state enters
//! only through the first layer's input product, so the recurrent product `W_hh h` is formed once
//! per step (it is part of the forward pass) and each Jacobian column costs one 4H-vector
//! (a scaled column of `W_ih`), a few multiplies per hidden unit and the head.

use crate::kernel::{CellTrace, CellWeights, Real, TangentCoef, dot, dots};

/// The LSTM memory `(h, c)` of every layer, in `f64`.
#[derive(Debug, Clone, PartialEq)]
pub struct LstmMemory {
    layers: usize,
    hidden: usize,
    /// Hidden states, `layers x H`.
    h: Vec<f64>,
    /// Cell states, `layers x H`.
    c: Vec<f64>,
}

impl LstmMemory {
    /// A zero memory, the state the surrogate starts every trajectory from.
    pub fn zeros(layers: usize, hidden: usize) -> Self {
        Self {
            layers,
            hidden,
            h: vec![0.0; layers * hidden],
            c: vec![0.0; layers * hidden],
        }
    }

    /// Number of layers.
    pub fn layers(&self) -> usize {
        self.layers
    }

    /// The hidden state of `layer`.
    pub fn h(&self, layer: usize) -> &[f64] {
        &self.h[layer * self.hidden..(layer + 1) * self.hidden]
    }

    /// The cell state of `layer`.
    pub fn c(&self, layer: usize) -> &[f64] {
        &self.c[layer * self.hidden..(layer + 1) * self.hidden]
    }
}

/// The surrogate's one-step transition `x_k = f(x_{k-1}, u_k; memory)` in plain Rust, its
/// arithmetic in `T` (`f32` by default, see the [module docs](self)).
///
/// # Examples
///
/// A step, a scratch from it and one allocation-free step:
///
/// ```
/// # fn demo(surrogate: &twinfault_learn::Surrogate) {
/// let step = surrogate.to_step::<f32>();
/// let mut scratch = step.scratch();
/// let (n, m) = (step.state_dim(), step.input_dim());
/// let (x, u, mut x_next) = (vec![0.0; n], vec![0.0; m], vec![0.0; n]);
/// let mut memory = step.initial_memory();
/// step.step_into(&mut memory, &mut scratch, &x, &u, &mut x_next, None, None);
/// # }
/// ```
///
/// The same with the scratch of an `f64` step does not compile (a `StepScratch<f64>` is not a
/// `StepScratch<f32>`):
///
/// ```compile_fail
/// # fn demo(surrogate: &twinfault_learn::Surrogate) {
/// let step = surrogate.to_step::<f32>();
/// let mut scratch = surrogate.to_step::<f64>().scratch();
/// let (n, m) = (step.state_dim(), step.input_dim());
/// let (x, u, mut x_next) = (vec![0.0; n], vec![0.0; m], vec![0.0; n]);
/// let mut memory = step.initial_memory();
/// step.step_into(&mut memory, &mut scratch, &x, &u, &mut x_next, None, None);
/// # }
/// ```
#[derive(Debug, Clone)]
pub struct SurrogateStep<T: Real = f32> {
    /// State size.
    n: usize,
    /// Command size.
    m: usize,
    /// Hidden size `H`.
    hidden: usize,
    /// `x_k = alpha x_{k-1} + y`, `y` the head's output in physical units.
    alpha: f64,
    /// The layers, the feature map folded into the first.
    cells: Vec<CellWeights<T>>,
    /// Head, transposed and scaled to physical units: `n` rows of `H`.
    head_t: Vec<T>,
    /// Head bias in physical units, `n`.
    head_b: Vec<T>,
    /// Typical size of each state component (its training standard deviation), for FD steps.
    typical: Vec<f64>,
}

/// Reusable buffers for [`SurrogateStep::step_into`] in the step's precision `T`; make one per
/// thread with [`SurrogateStep::scratch`].
#[derive(Debug, Clone)]
pub struct StepScratch<T: Real = f32> {
    input: Vec<T>,
    h: Vec<T>,
    c: Vec<T>,
    traces: Vec<CellTrace<T>>,
    coef: TangentCoef<T>,
    /// Tangents of the hidden state, one H-row per direction (`n + m` rows).
    dh: Vec<T>,
    dh_next: Vec<T>,
    /// Tangents of a layer's pre-activations, one 4H-row per direction.
    dz: Vec<T>,
    /// One output's Jacobian row, all directions.
    row: Vec<T>,
}

/// One step of [`SurrogateStep::step_batch`]: the arguments of
/// [`step_into`](SurrogateStep::step_into), the memory advanced in place.
#[derive(Debug)]
pub struct StepRequest<'a> {
    /// The memory before the step; after it, the advanced memory.
    pub memory: &'a mut LstmMemory,
    /// `x_{k-1}` (n).
    pub x: &'a [f64],
    /// `u_k` (m).
    pub u: &'a [f64],
    /// Receives `x_k` (n).
    pub x_next: &'a mut [f64],
    /// Receives `d x_k / d x_{k-1}` (n x n, row-major) when given.
    pub dx: Option<&'a mut [f64]>,
    /// Receives `d x_k / d u_k` (n x m, row-major) when given.
    pub du: Option<&'a mut [f64]>,
}

/// Reusable buffers for [`SurrogateStep::step_batch`] in the step's precision `T` (grown to the
/// largest batch seen); make one per thread with [`SurrogateStep::batch_scratch`].
#[derive(Debug, Clone)]
pub struct BatchScratch<T: Real = f32> {
    scratches: Vec<StepScratch<T>>,
    /// `[h; input]` of every step of the batch, for the current layer.
    acts: Vec<T>,
}

/// One layer as exported from burn (acting on the network input; folded when built).
#[derive(Debug, Clone)]
pub(crate) struct ExportedLayer {
    /// Input size of the layer.
    pub d_in: usize,
    /// `d_in` rows of `4H`, gates `[i, f, g, o]`, acting on the normalized input.
    pub w_ih: Vec<f64>,
    /// `H` rows of `4H`.
    pub w_hh: Vec<f64>,
    /// `4H`.
    pub bias: Vec<f64>,
}

/// What the exporter hands over: layers acting on normalized inputs, a head producing `y`, and
/// the affine maps around them.
#[derive(Debug, Clone)]
pub(crate) struct StepParts {
    pub n: usize,
    pub m: usize,
    pub hidden: usize,
    pub layers: Vec<ExportedLayer>,
    /// `[H, n]` row-major.
    pub head_w: Vec<f64>,
    pub head_b: Vec<f64>,
    /// Network input `a = A [x, u] + c`: `A` is `d_in x (n + m)` row-major.
    pub feat_a: Vec<f64>,
    pub feat_c: Vec<f64>,
    /// `x_k = alpha x_{k-1} + offset + scale y`.
    pub alpha: f64,
    pub offset: Vec<f64>,
    pub scale: Vec<f64>,
    pub typical: Vec<f64>,
}

impl<T: Real> SurrogateStep<T> {
    pub(crate) fn from_parts(p: &StepParts) -> Self {
        let hs = p.hidden;
        let cells = p
            .layers
            .iter()
            .enumerate()
            .map(|(l, layer)| {
                let mut w_ih = layer.w_ih.clone();
                let mut bias = layer.bias.clone();
                if l == 0 {
                    // The feature map a = A v + c folded in: z = W a + b = (W A) v + (b + W c).
                    let w = p.n + p.m;
                    let row = |f: usize| &layer.w_ih[f * 4 * hs..(f + 1) * 4 * hs];
                    w_ih = vec![0.0; w * 4 * hs];
                    for i in 0..w {
                        let out = &mut w_ih[i * 4 * hs..(i + 1) * 4 * hs];
                        for f in 0..layer.d_in {
                            let a = p.feat_a[f * w + i];
                            if a != 0.0 {
                                for (o, r) in out.iter_mut().zip(row(f)) {
                                    *o += a * r;
                                }
                            }
                        }
                    }
                    for f in 0..layer.d_in {
                        for (b, r) in bias.iter_mut().zip(row(f)) {
                            *b += p.feat_c[f] * r;
                        }
                    }
                }
                let d_in = if l == 0 { p.n + p.m } else { layer.d_in };
                let w_hh: Vec<T> = layer.w_hh.iter().map(|&v| T::from_f64(v)).collect();
                let bias: Vec<T> = bias.into_iter().map(T::from_f64).collect();
                CellWeights::new(
                    d_in,
                    hs,
                    w_ih.into_iter().map(T::from_f64).collect(),
                    &w_hh,
                    &bias,
                )
            })
            .collect();
        let mut head_t = vec![T::ZERO; p.n * hs];
        for k in 0..hs {
            for i in 0..p.n {
                head_t[i * hs + k] = T::from_f64(p.scale[i] * p.head_w[k * p.n + i]);
            }
        }
        let head_b = (0..p.n)
            .map(|i| T::from_f64(p.offset[i] + p.scale[i] * p.head_b[i]))
            .collect();
        Self {
            n: p.n,
            m: p.m,
            hidden: hs,
            alpha: p.alpha,
            cells,
            head_t,
            head_b,
            typical: p.typical.clone(),
        }
    }

    /// Filter-state size `n = 3 + M`: `[x, y, z, q_1..q_M]` (m, rad).
    pub fn state_dim(&self) -> usize {
        self.n
    }

    /// Input size `m = M`: the diagnosed motors' commands (rad).
    pub fn input_dim(&self) -> usize {
        self.m
    }

    /// LSTM hidden size.
    pub fn hidden_size(&self) -> usize {
        self.hidden
    }

    /// Number of LSTM layers.
    pub fn layers(&self) -> usize {
        self.cells.len()
    }

    /// The memory every trajectory starts from (zeros, as in training).
    pub fn initial_memory(&self) -> LstmMemory {
        LstmMemory::zeros(self.cells.len(), self.hidden)
    }

    /// Buffers for [`step_into`](Self::step_into).
    pub fn scratch(&self) -> StepScratch<T> {
        let hs = self.hidden;
        let layers = self.cells.len();
        let dirs = self.n + self.m;
        StepScratch {
            input: vec![T::ZERO; (self.n + self.m).max(hs)],
            h: vec![T::ZERO; layers * hs],
            c: vec![T::ZERO; layers * hs],
            traces: (0..layers).map(|_| CellTrace::new(hs)).collect(),
            coef: TangentCoef::new(hs),
            dh: vec![T::ZERO; dirs * hs],
            dh_next: vec![T::ZERO; dirs * hs],
            dz: vec![T::ZERO; dirs * 4 * hs],
            row: vec![T::ZERO; dirs],
        }
    }

    /// The allocation-free step: advances `mem` in place, writes `x_next` and, when given, the
    /// exact Jacobians `dx = d x_next / d x` (n x n, row-major) and `du = d x_next / d u` (n x m).
    ///
    /// # Panics
    /// If a slice has the wrong length.
    #[allow(clippy::too_many_arguments)]
    pub fn step_into(
        &self,
        mem: &mut LstmMemory,
        scratch: &mut StepScratch<T>,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
        dx: Option<&mut [f64]>,
        du: Option<&mut [f64]>,
    ) {
        self.load(mem, scratch, x, u, x_next);
        let hs = self.hidden;
        for (l, cell) in self.cells.iter().enumerate() {
            let h = &mut scratch.h[l * hs..(l + 1) * hs];
            let c = &mut scratch.c[l * hs..(l + 1) * hs];
            cell.step(&scratch.input[..cell.d_in], h, c, &mut scratch.traces[l]);
            scratch.input[..hs].copy_from_slice(h);
        }
        self.finish(mem, scratch, x, x_next, dx, du);
    }

    /// Buffers for [`step_batch`](Self::step_batch).
    pub fn batch_scratch(&self) -> BatchScratch<T> {
        BatchScratch {
            scratches: Vec::new(),
            acts: Vec::new(),
        }
    }

    /// Several independent [`step_into`](Self::step_into) calls at once, e.g. the observers of
    /// a filter bank at one time step. A single step at hidden size 64 waits for its gate
    /// weights to stream in from the L2 cache; here each weight vector loaded serves up to six
    /// steps. Every request's results are bit-for-bit those of `step_into` on the same
    /// arguments.
    ///
    /// # Panics
    /// If a slice has the wrong length.
    pub fn step_batch(&self, requests: &mut [StepRequest<'_>], scratch: &mut BatchScratch<T>) {
        let hs = self.hidden;
        let k = requests.len();
        if scratch.scratches.len() < k {
            let more = k - scratch.scratches.len();
            scratch.scratches.extend((0..more).map(|_| self.scratch()));
        }
        let scratches = &mut scratch.scratches[..k];
        for (r, s) in requests.iter().zip(scratches.iter_mut()) {
            self.load(r.memory, s, r.x, r.u, r.x_next);
        }
        for (l, cell) in self.cells.iter().enumerate() {
            let width = hs + cell.d_in;
            scratch.acts.resize(k * width, T::ZERO);
            for (a, s) in scratch.acts.chunks_exact_mut(width).zip(scratches.iter()) {
                a[..hs].copy_from_slice(&s.h[l * hs..(l + 1) * hs]);
                a[hs..].copy_from_slice(&s.input[..cell.d_in]);
            }
            let acts: Vec<&[T]> = scratch.acts.chunks_exact(width).collect();
            let mut outs: Vec<&mut [T]> = scratches
                .iter_mut()
                .map(|s| s.traces[l].padded.as_mut_slice())
                .collect();
            cell.preactivations_batch(&acts, &mut outs);
            for s in scratches.iter_mut() {
                let h = &mut s.h[l * hs..(l + 1) * hs];
                let c = &mut s.c[l * hs..(l + 1) * hs];
                cell.activate(h, c, &mut s.traces[l]);
                s.input[..hs].copy_from_slice(h);
            }
        }
        for (r, s) in requests.iter_mut().zip(scratches.iter_mut()) {
            self.finish(
                r.memory,
                s,
                r.x,
                r.x_next,
                r.dx.as_deref_mut(),
                r.du.as_deref_mut(),
            );
        }
    }

    /// Loads `x`, `u` and the memory into the scratch.
    fn load(&self, mem: &LstmMemory, s: &mut StepScratch<T>, x: &[f64], u: &[f64], x_next: &[f64]) {
        let n = self.n;
        assert_eq!(x.len(), n, "state length");
        assert_eq!(u.len(), self.m, "command length");
        assert_eq!(x_next.len(), n, "next-state length");
        for (d, &v) in s.input.iter_mut().zip(x.iter().chain(u)) {
            *d = T::from_f64(v);
        }
        for (d, &v) in s.h.iter_mut().zip(&mem.h) {
            *d = T::from_f64(v);
        }
        for (d, &v) in s.c.iter_mut().zip(&mem.c) {
            *d = T::from_f64(v);
        }
    }

    /// One step: the prediction of `x_k` from `x = x_{k-1}` and `u = u_k`, and the new memory.
    pub fn step(&self, mem: &LstmMemory, x: &[f64], u: &[f64], x_next: &mut [f64]) -> LstmMemory {
        let mut next = mem.clone();
        self.step_into(&mut next, &mut self.scratch(), x, u, x_next, None, None);
        next
    }

    /// [`step`](Self::step) plus the exact Jacobians: `dx = d x_next / d x` (n x n, row-major)
    /// and, if given, `du = d x_next / d u` (n x m), by forward-mode differentiation through the
    /// cell with the memory held fixed.
    pub fn step_jacobian(
        &self,
        mem: &LstmMemory,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
        dx: &mut [f64],
        du: Option<&mut [f64]>,
    ) -> LstmMemory {
        let mut next = mem.clone();
        self.step_into(&mut next, &mut self.scratch(), x, u, x_next, Some(dx), du);
        next
    }

    /// The relative step [`step_jacobian_fd`](Self::step_jacobian_fd) should use for this
    /// precision: the square root of the machine epsilon.
    pub fn default_fd_step(&self) -> f64 {
        T::EPSILON.to_f64().sqrt()
    }

    /// [`step`](Self::step) plus forward-difference Jacobians as in the paper,
    /// `df/dx_j ~ (f(x + d e_j) - f(x)) / d`, with Steihaug & Wolfbrandt's step
    /// `d = rel_step * max(|x_j|, typ_j)` (`typ_j`: the component's training standard deviation)
    /// and `d` recomputed as `(x_j + d) - x_j` so it is exactly representable.
    #[allow(clippy::too_many_arguments)]
    pub fn step_jacobian_fd(
        &self,
        mem: &LstmMemory,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
        dx: &mut [f64],
        du: Option<&mut [f64]>,
        rel_step: f64,
    ) -> LstmMemory {
        let (n, m) = (self.n, self.m);
        let mut scratch = self.scratch();
        let mut next = mem.clone();
        self.step_into(&mut next, &mut scratch, x, u, x_next, None, None);
        let mut xp = x.to_vec();
        let mut up = u.to_vec();
        let mut f = vec![0.0; n];
        let mut column = |xp: &[f64], up: &[f64], d: f64, col: usize, out: &mut [f64], width| {
            let mut tmp = mem.clone();
            self.step_into(&mut tmp, &mut scratch, xp, up, &mut f, None, None);
            for i in 0..n {
                out[i * width + col] = (f[i] - x_next[i]) / d;
            }
        };
        for j in 0..n {
            let d0 = rel_step * x[j].abs().max(self.typical[j]);
            xp[j] = x[j] + d0;
            let d = xp[j] - x[j];
            column(&xp, &up, d, j, dx, n);
            xp[j] = x[j];
        }
        if let Some(du) = du {
            for j in 0..m {
                let d0 = rel_step * u[j].abs().max(self.typical[n + j]);
                up[j] = u[j] + d0;
                let d = up[j] - u[j];
                column(&xp, &up, d, j, du, m);
                up[j] = u[j];
            }
        }
        next
    }

    /// Free run from `x0` (the state at step 0) through `commands` (`steps x m`, row-major, the
    /// commands of steps `1..=steps`): the predicted states of steps `1..=steps`, `steps x n`.
    pub fn free_run(&self, x0: &[f64], commands: &[f64]) -> Vec<f64> {
        let n = self.n;
        let steps = commands.len() / self.m;
        let mut out = vec![0.0; steps * n];
        let mut mem = self.initial_memory();
        let mut scratch = self.scratch();
        let mut prev = x0.to_vec();
        for (k, u) in commands.chunks_exact(self.m).enumerate() {
            let row = &mut out[k * n..(k + 1) * n];
            self.step_into(&mut mem, &mut scratch, &prev, u, row, None, None);
            prev.copy_from_slice(row);
        }
        out
    }

    /// Teacher-forced one-step predictions: with `states` (`steps x n`) and `commands`
    /// (`steps x m`) of one trajectory, the prediction of each state `k >= 1` from the true
    /// state `k - 1`, memory carried along; `(steps - 1) x n`.
    pub fn one_step(&self, states: &[f64], commands: &[f64]) -> Vec<f64> {
        let (n, m) = (self.n, self.m);
        let steps = states.len() / n;
        let mut out = vec![0.0; steps.saturating_sub(1) * n];
        let mut mem = self.initial_memory();
        let mut scratch = self.scratch();
        for k in 1..steps {
            self.step_into(
                &mut mem,
                &mut scratch,
                &states[(k - 1) * n..k * n],
                &commands[k * m..(k + 1) * m],
                &mut out[(k - 1) * n..k * n],
                None,
                None,
            );
        }
        out
    }

    /// The head, the memory written back and the Jacobians, once the layers have run.
    fn finish(
        &self,
        mem: &mut LstmMemory,
        s: &mut StepScratch<T>,
        x: &[f64],
        x_next: &mut [f64],
        dx: Option<&mut [f64]>,
        du: Option<&mut [f64]>,
    ) {
        let (n, m, hs) = (self.n, self.m, self.hidden);
        let top = &s.h[(self.cells.len() - 1) * hs..];
        for i in 0..n {
            let y = self.head_b[i] + dot(&self.head_t[i * hs..(i + 1) * hs], top);
            x_next[i] = self.alpha * x[i] + y.to_f64();
        }
        for (d, &v) in mem.h.iter_mut().zip(&s.h) {
            *d = v.to_f64();
        }
        for (d, &v) in mem.c.iter_mut().zip(&s.c) {
            *d = v.to_f64();
        }
        if dx.is_none() && du.is_none() {
            return;
        }
        // Directions: the n state components, then (if asked) the m commands.
        let dirs = if du.is_some() { n + m } else { n };
        for (l, cell) in self.cells.iter().enumerate() {
            s.coef.fill(&s.traces[l]);
            let h4 = 4 * hs;
            if l > 0 {
                // The pre-activations' tangents, every direction at once.
                crate::kernel::rows_times(
                    &s.dh[..dirs * hs],
                    &cell.w_ih,
                    hs,
                    h4,
                    &mut s.dz[..dirs * h4],
                );
            }
            for d in 0..dirs {
                let dh = &mut s.dh_next[d * hs..(d + 1) * hs];
                let dz = if l == 0 {
                    &cell.w_ih[d * h4..(d + 1) * h4]
                } else {
                    &s.dz[d * h4..(d + 1) * h4]
                };
                CellWeights::tangent(&s.coef, dz, dh);
            }
            std::mem::swap(&mut s.dh, &mut s.dh_next);
        }
        if let Some(dx) = &dx {
            assert_eq!(dx.len(), n * n, "dx must be n x n");
        }
        if let Some(du) = &du {
            assert_eq!(du.len(), n * m, "du must be n x m");
        }
        let (mut dx, mut du) = (dx, du);
        for i in 0..n {
            let w = &self.head_t[i * hs..(i + 1) * hs];
            let row = &mut s.row[..dirs];
            dots(w, &s.dh[..dirs * hs], row);
            if let Some(dx) = dx.as_deref_mut() {
                for j in 0..n {
                    let v = row[j].to_f64();
                    dx[i * n + j] = if i == j { self.alpha + v } else { v };
                }
            }
            if let Some(du) = du.as_deref_mut() {
                for j in 0..m {
                    du[i * m + j] = row[n + j].to_f64();
                }
            }
        }
    }
}
