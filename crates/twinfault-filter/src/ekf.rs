//! The extended Kalman filter of the paper's Sect. 3.2, with a Joseph-form covariance update.
//!
//! Predict: `x̂_{k|k-1} = f(x̂_{k-1|k-1}, u_k)`, `P_{k|k-1} = F P Fᵀ + Q` with `F = ∂f/∂x` at
//! `x̂_{k-1|k-1}`. Update: innovation `y_k = z_k − h(x̂_{k|k-1})`, `S = H P Hᵀ + R` with
//! `H = ∂h/∂x` at `x̂_{k|k-1}`, gain `K = P Hᵀ S⁻¹` (by a Cholesky solve), `x̂_{k|k} = x̂_{k|k-1} + K y`
//! and the Joseph form `P_{k|k} = (I − KH) P (I − KH)ᵀ + K R Kᵀ`, then symmetrised. The Joseph form
//! equals the paper's `(I − KH) P` in exact arithmetic and keeps `P` symmetric positive definite in
//! floating point.
//!
//! [`EkfCore`] holds one filter's state and preallocated workspace but not the model, so several
//! observers (the diagnosis bank) can share one model; [`Ekf`] bundles a core with a model.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::error::FilterError;
use crate::jacobian::{FdScratch, JacobianConfig, fd_columns};
use crate::linalg;
use crate::model::{DynamicsModel, ModelDims};

const LN_2PI: f64 = 1.837_877_066_409_345_3;

/// A covariance matrix as written in a configuration file.
///
/// In TOML: `{ isotropic = 1e-4 }`, `{ diagonal = [1e-4, 1e-4, 4e-4] }` or
/// `{ full = [[1e-4, 0.0], [0.0, 1e-4]] }` (rows).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Covariance {
    /// `σ² · I` with the given variance `σ²`.
    Isotropic(f64),
    /// A diagonal matrix with these variances.
    Diagonal(Vec<f64>),
    /// A full symmetric matrix given by rows.
    Full(Vec<Vec<f64>>),
}

impl Covariance {
    /// Builds the `dim`×`dim` matrix and checks it: finite, symmetric, positive semi-definite, or
    /// positive definite when `definite` is set. Errors name `field`.
    pub fn resolve(
        &self,
        dim: usize,
        definite: bool,
        field: &str,
    ) -> Result<DMatrix<f64>, FilterError> {
        let err = |reason: String| FilterError::config(field, reason);
        let m = match self {
            Covariance::Isotropic(v) => DMatrix::from_diagonal_element(dim, dim, *v),
            Covariance::Diagonal(d) => {
                if d.len() != dim {
                    return Err(err(format!(
                        "diagonal has {} entries, the model needs {dim}",
                        d.len()
                    )));
                }
                DMatrix::from_diagonal(&DVector::from_column_slice(d))
            }
            Covariance::Full(rows) => {
                if rows.len() != dim || rows.iter().any(|r| r.len() != dim) {
                    return Err(err(format!("must be {dim}×{dim} (rows of {dim})")));
                }
                DMatrix::from_fn(dim, dim, |i, j| rows[i][j])
            }
        };
        if let Some(v) = m.iter().find(|v| !v.is_finite()) {
            return Err(err(format!("contains the non-finite value {v}")));
        }
        let scale = m.amax().max(f64::MIN_POSITIVE);
        let asym = (&m - m.transpose()).amax();
        if asym > 1e-12 * scale {
            return Err(err(format!("is not symmetric (max |A − Aᵀ| = {asym:e})")));
        }
        if dim > 0 {
            let min_eig = m.clone().symmetric_eigen().eigenvalues.min();
            if definite && min_eig <= 0.0 {
                return Err(err(format!(
                    "must be positive definite (min eigenvalue {min_eig:e})"
                )));
            }
            if min_eig < -1e-12 * scale {
                return Err(err(format!(
                    "must be positive semi-definite (min eigenvalue {min_eig:e})"
                )));
            }
        }
        Ok(m)
    }
}

/// Noise and initial covariances and the Jacobian settings of one EKF.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EkfConfig {
    /// Process noise covariance `Q` (n×n, positive semi-definite) (default: `{ isotropic = 1e-6 }`).
    pub process_noise: Covariance,
    /// Measurement noise covariance `R` (p×p, positive definite) (default: `{ isotropic = 1e-4 }`).
    pub measurement_noise: Covariance,
    /// Initial state covariance `P_0` (n×n, positive semi-definite)
    /// (default: `{ isotropic = 1e-4 }`).
    pub initial_covariance: Covariance,
    /// Exact or finite-difference Jacobians (default: see [`JacobianConfig`]).
    pub jacobian: JacobianConfig,
}

impl Default for EkfConfig {
    fn default() -> Self {
        EkfConfig {
            process_noise: Covariance::Isotropic(1e-6),
            measurement_noise: Covariance::Isotropic(1e-4),
            initial_covariance: Covariance::Isotropic(1e-4),
            jacobian: JacobianConfig::default(),
        }
    }
}

/// The matrices of an [`EkfConfig`] resolved against a model's dimensions.
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseMatrices {
    /// `Q` (n×n).
    pub process: DMatrix<f64>,
    /// `R` (p×p).
    pub measurement: DMatrix<f64>,
    /// `P_0` (n×n).
    pub initial: DMatrix<f64>,
}

impl EkfConfig {
    /// Validates against the model dimensions (finite, symmetric, PSD, `R` positive definite,
    /// sizes) and returns the matrices. Errors name the field.
    pub fn check(&self, dims: ModelDims) -> Result<NoiseMatrices, FilterError> {
        self.jacobian
            .check()
            .map_err(|e| e.in_section("jacobian"))?;
        Ok(NoiseMatrices {
            process: self
                .process_noise
                .resolve(dims.state, false, "process_noise")?,
            measurement: self.measurement_noise.resolve(
                dims.measurement,
                true,
                "measurement_noise",
            )?,
            initial: self
                .initial_covariance
                .resolve(dims.state, false, "initial_covariance")?,
        })
    }
}

/// What one update step reports.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StepStats {
    /// `‖y_k‖²`, the squared innovation norm (the residual the RMSE is built from).
    pub squared_norm: f64,
    /// `y_kᵀ S_k⁻¹ y_k`, the normalised innovation squared (χ²(p) under the model).
    pub nis: f64,
    /// `ln N(y_k; 0, S_k)`.
    pub log_likelihood: f64,
    /// `tr S_k`, the innovation variance the filter expects.
    pub trace_s: f64,
}

/// One EKF's state, covariance and workspace, without the model.
///
/// All buffers are allocated at construction; [`predict`](Self::predict) and
/// [`update`](Self::update) do not allocate (beyond what the model's own `transition` does).
#[derive(Debug, Clone)]
pub struct EkfCore<Mem> {
    n: usize,
    m: usize,
    p: usize,
    x: DVector<f64>,
    cov: DMatrix<f64>,
    q: DMatrix<f64>,
    r: DMatrix<f64>,
    jac: JacobianConfig,
    memory: Mem,
    steps: usize,
    // workspace
    x_next: DVector<f64>,
    f: DMatrix<f64>,
    tmp_nn: DMatrix<f64>,
    a_nn: DMatrix<f64>,
    h: DMatrix<f64>,
    z_pred: DVector<f64>,
    y: DVector<f64>,
    s: DMatrix<f64>,
    l: DMatrix<f64>,
    pht: DMatrix<f64>,
    k: DMatrix<f64>,
    kr: DMatrix<f64>,
    solve: Vec<f64>,
    fd: FdScratch,
}

fn check_len(what: &'static str, expected: usize, found: usize) -> Result<(), FilterError> {
    if expected == found {
        Ok(())
    } else {
        Err(FilterError::DimensionMismatch {
            what,
            expected,
            found,
        })
    }
}

fn check_shape(
    what: &'static str,
    m: &DMatrix<f64>,
    rows: usize,
    cols: usize,
) -> Result<(), FilterError> {
    check_len(what, rows * cols, m.nrows() * m.ncols())?;
    if m.nrows() != rows {
        return Err(FilterError::DimensionMismatch {
            what,
            expected: rows,
            found: m.nrows(),
        });
    }
    Ok(())
}

impl<Mem: Clone> EkfCore<Mem> {
    /// A filter from explicit matrices: initial state `x0` (n), `P_0`, `Q` (n×n), `R` (p×p), the
    /// input dimension `m` and the initial model memory. Checks sizes and finiteness (not
    /// definiteness; use [`EkfConfig::check`] or [`Covariance::resolve`] for that).
    #[allow(clippy::too_many_arguments)]
    pub fn from_parts(
        x0: &[f64],
        p0: DMatrix<f64>,
        q: DMatrix<f64>,
        r: DMatrix<f64>,
        input_dim: usize,
        jacobian: JacobianConfig,
        memory: Mem,
    ) -> Result<Self, FilterError> {
        let n = x0.len();
        let p = r.nrows();
        if n == 0 {
            return Err(FilterError::Empty {
                what: "state vector",
            });
        }
        if p == 0 {
            return Err(FilterError::Empty {
                what: "measurement vector",
            });
        }
        check_shape("initial covariance P0", &p0, n, n)?;
        check_shape("process noise Q", &q, n, n)?;
        check_shape("measurement noise R", &r, p, p)?;
        jacobian.check().map_err(|e| e.in_section("jacobian"))?;
        for (what, v) in [
            ("initial state", x0),
            ("initial covariance P0", p0.as_slice()),
            ("process noise Q", q.as_slice()),
            ("measurement noise R", r.as_slice()),
        ] {
            if !linalg::all_finite(v) {
                return Err(FilterError::NonFinite { what, step: 0 });
            }
        }
        Ok(EkfCore {
            n,
            m: input_dim,
            p,
            x: DVector::from_column_slice(x0),
            cov: p0,
            q,
            r,
            jac: jacobian,
            memory,
            steps: 0,
            x_next: DVector::zeros(n),
            f: DMatrix::zeros(n, n),
            tmp_nn: DMatrix::zeros(n, n),
            a_nn: DMatrix::zeros(n, n),
            h: DMatrix::zeros(p, n),
            z_pred: DVector::zeros(p),
            y: DVector::zeros(p),
            s: DMatrix::zeros(p, p),
            l: DMatrix::zeros(p, p),
            pht: DMatrix::zeros(n, p),
            k: DMatrix::zeros(n, p),
            kr: DMatrix::zeros(n, p),
            solve: vec![0.0; p],
            fd: FdScratch::new(n, n.max(p)),
        })
    }

    /// A filter for `model` from a configuration and an initial state.
    pub fn new<M>(model: &M, config: &EkfConfig, x0: &[f64]) -> Result<Self, FilterError>
    where
        M: DynamicsModel<Memory = Mem> + ?Sized,
    {
        let dims = ModelDims::of(model);
        check_len("initial state x0", dims.state, x0.len())?;
        let mats = config.check(dims)?;
        Self::from_parts(
            x0,
            mats.initial,
            mats.process,
            mats.measurement,
            dims.input,
            config.jacobian.clone(),
            model.initial_memory(),
        )
    }

    /// Restarts from `x0`, `P_0` and `memory`, keeping `Q`, `R` and the workspace.
    pub fn reset(&mut self, x0: &[f64], p0: &DMatrix<f64>, memory: Mem) -> Result<(), FilterError> {
        check_len("initial state x0", self.n, x0.len())?;
        check_shape("initial covariance P0", p0, self.n, self.n)?;
        self.x.as_mut_slice().copy_from_slice(x0);
        self.cov.copy_from(p0);
        self.memory = memory;
        self.steps = 0;
        Ok(())
    }

    /// Continues from an estimate saved from a filter of the same dimensions after `steps`
    /// updates: `x̂`, `P` (column-major) and the model memory. The filter then computes exactly
    /// what the saved one computed next. An estimate of fewer states fills the leading ones;
    /// the others start at 0 with no variance or correlation (for the caller to set).
    pub(crate) fn resume(&mut self, x: &[f64], cov: &[f64], memory: &Mem, steps: usize) {
        let k = x.len();
        if k == self.n {
            self.x.as_mut_slice().copy_from_slice(x);
            self.cov.as_mut_slice().copy_from_slice(cov);
        } else {
            // The leading states of a bigger filter; the others at 0, uncorrelated.
            self.x.fill(0.0);
            self.x.as_mut_slice()[..k].copy_from_slice(x);
            self.cov.fill(0.0);
            for (c, column) in cov.chunks_exact(k).enumerate() {
                self.cov.view_mut((0, c), (k, 1)).copy_from_slice(column);
            }
        }
        self.memory.clone_from(memory);
        self.steps = steps;
    }

    /// The prediction step: `x̂ ← f(x̂, u)`, `P ← F P Fᵀ + Q`, memory advanced.
    pub fn predict<M>(&mut self, model: &mut M, u: &[f64]) -> Result<(), FilterError>
    where
        M: DynamicsModel<Memory = Mem> + ?Sized,
    {
        check_len("input u", self.m, u.len())?;
        let n = self.n;
        let exact = if self.jac.exact {
            model.transition_jacobian(
                &self.memory,
                self.x.as_slice(),
                u,
                self.x_next.as_mut_slice(),
                &mut self.f,
                None,
            )
        } else {
            None
        };
        let memory = match exact {
            Some(mem) => mem,
            None => {
                let mem = model.transition(
                    &self.memory,
                    self.x.as_slice(),
                    u,
                    self.x_next.as_mut_slice(),
                );
                let memory = &self.memory;
                fd_columns(
                    self.x.as_slice(),
                    self.x_next.as_slice(),
                    &self.jac,
                    &mut self.f,
                    &mut self.fd,
                    |xp, out| {
                        model.transition(memory, xp, u, &mut out[..n]);
                    },
                );
                mem
            }
        };
        if !linalg::all_finite(self.x_next.as_slice()) {
            return Err(FilterError::NonFinite {
                what: "predicted state",
                step: self.steps,
            });
        }
        if !linalg::all_finite(self.f.as_slice()) {
            return Err(FilterError::NonFinite {
                what: "state Jacobian F",
                step: self.steps,
            });
        }
        // P ← F P Fᵀ + Q (upper triangle, mirrored: exactly symmetric)
        linalg::mul(&mut self.tmp_nn, &self.f, &self.cov);
        self.cov.copy_from(&self.q);
        linalg::mul_bt_acc_sym(&mut self.cov, &self.tmp_nn, &self.f);
        std::mem::swap(&mut self.x, &mut self.x_next);
        self.memory = memory;
        Ok(())
    }

    /// The correction step with measurement `z`: innovation against `h(x̂_{k|k-1})`, Cholesky
    /// gain, Joseph-form covariance. Returns the innovation statistics of this step.
    pub fn update<M>(&mut self, model: &M, z: &[f64]) -> Result<StepStats, FilterError>
    where
        M: DynamicsModel<Memory = Mem> + ?Sized,
    {
        check_len("measurement z", self.p, z.len())?;
        let (n, p) = (self.n, self.p);
        model.measure(self.x.as_slice(), self.z_pred.as_mut_slice());
        let exact = self.jac.exact && model.measure_jacobian(self.x.as_slice(), &mut self.h);
        if !exact {
            fd_columns(
                self.x.as_slice(),
                self.z_pred.as_slice(),
                &self.jac,
                &mut self.h,
                &mut self.fd,
                |xp, out| model.measure(xp, &mut out[..p]),
            );
        }
        if !linalg::all_finite(self.z_pred.as_slice()) || !linalg::all_finite(self.h.as_slice()) {
            return Err(FilterError::NonFinite {
                what: "predicted measurement or its Jacobian H",
                step: self.steps,
            });
        }
        let mut squared_norm = 0.0;
        for ((y, zi), zp) in self.y.iter_mut().zip(z).zip(self.z_pred.iter()) {
            *y = zi - zp;
            squared_norm += *y * *y;
        }
        if !squared_norm.is_finite() {
            return Err(FilterError::NonFinite {
                what: "innovation",
                step: self.steps,
            });
        }
        // P Hᵀ (n×p) and S = H P Hᵀ + R (p×p)
        linalg::mul_bt(&mut self.pht, &self.cov, &self.h);
        linalg::mul(&mut self.s, &self.h, &self.pht);
        self.s += &self.r;
        linalg::symmetrize(&mut self.s);
        self.l.copy_from(&self.s);
        if !linalg::cholesky_in_place(&mut self.l) {
            return Err(FilterError::NotPositiveDefinite {
                what: "innovation covariance S",
                step: self.steps,
            });
        }
        // K = P Hᵀ S⁻¹ by a Cholesky solve of K S = P Hᵀ
        self.k.copy_from(&self.pht);
        linalg::right_cholesky_solve(&self.l, &mut self.k);
        // log N(y; 0, S) = −½ (yᵀS⁻¹y + ln det S + p ln 2π)
        self.solve.copy_from_slice(self.y.as_slice());
        linalg::forward_sub(&self.l, &mut self.solve);
        let nis: f64 = self.solve.iter().map(|w| w * w).sum();
        let log_det: f64 = 2.0 * (0..p).map(|i| self.l[(i, i)].ln()).sum::<f64>();
        let log_likelihood = -0.5 * (nis + log_det + p as f64 * LN_2PI);
        let trace_s = self.s.trace();
        // x̂ ← x̂ + K y
        for (kc, yj) in self.k.as_slice().chunks_exact(n).zip(self.y.iter()) {
            for (xi, ki) in self.x.iter_mut().zip(kc) {
                *xi += ki * yj;
            }
        }
        // Joseph form P ← A P Aᵀ + K R Kᵀ with A = I − K H, evaluated as written: a congruence
        // of P plus a PSD term, first-order insensitive to errors in K; then symmetrised.
        linalg::mul(&mut self.a_nn, &self.k, &self.h);
        self.a_nn.neg_mut();
        for i in 0..n {
            self.a_nn[(i, i)] += 1.0;
        }
        linalg::mul(&mut self.tmp_nn, &self.a_nn, &self.cov);
        linalg::mul_bt(&mut self.cov, &self.tmp_nn, &self.a_nn);
        linalg::mul(&mut self.kr, &self.k, &self.r);
        linalg::mul_bt_acc(&mut self.cov, &self.kr, &self.k);
        linalg::symmetrize(&mut self.cov);
        if !linalg::all_finite(self.x.as_slice()) || !linalg::all_finite(self.cov.as_slice()) {
            return Err(FilterError::NonFinite {
                what: "updated state or covariance",
                step: self.steps,
            });
        }
        self.steps += 1;
        Ok(StepStats {
            squared_norm,
            nis,
            log_likelihood,
            trace_s,
        })
    }

    /// [`predict`](Self::predict) with `u_k`, then [`update`](Self::update) with `z_k`.
    pub fn step<M>(&mut self, model: &mut M, u: &[f64], z: &[f64]) -> Result<StepStats, FilterError>
    where
        M: DynamicsModel<Memory = Mem> + ?Sized,
    {
        self.predict(model, u)?;
        self.update(model, z)
    }

    /// The current estimate (`x̂_{k|k}` after an update, `x̂_{k|k-1}` after a prediction).
    pub fn state(&self) -> &[f64] {
        self.x.as_slice()
    }
    /// Mutable access to the estimate (e.g. to initialise an augmented component).
    pub fn state_mut(&mut self) -> &mut [f64] {
        self.x.as_mut_slice()
    }
    /// The current covariance `P`.
    pub fn covariance(&self) -> &DMatrix<f64> {
        &self.cov
    }
    /// Starts state component `i` afresh: `x̂[i] = value`, `P[i][i] = variance` and no
    /// covariance with the other components (a new, independent unknown).
    pub(crate) fn restart_component(&mut self, i: usize, value: f64, variance: f64) {
        self.x[i] = value;
        self.cov.row_mut(i).fill(0.0);
        self.cov.column_mut(i).fill(0.0);
        self.cov[(i, i)] = variance;
    }
    /// The model memory along this filter's estimated trajectory.
    pub fn memory(&self) -> &Mem {
        &self.memory
    }
    /// The last innovation `y_k = z_k − h(x̂_{k|k-1})`.
    pub fn innovation(&self) -> &[f64] {
        self.y.as_slice()
    }
    /// The last innovation covariance `S_k`.
    pub fn innovation_covariance(&self) -> &DMatrix<f64> {
        &self.s
    }
    /// The last one-step-ahead predicted measurement `h(x̂_{k|k-1})`.
    pub fn predicted_measurement(&self) -> &[f64] {
        self.z_pred.as_slice()
    }
    /// The last gain `K_k` (n×p).
    pub fn gain(&self) -> &DMatrix<f64> {
        &self.k
    }
    /// The last state Jacobian `F_k`.
    pub fn state_jacobian(&self) -> &DMatrix<f64> {
        &self.f
    }
    /// The last measurement Jacobian `H_k`.
    pub fn measurement_jacobian(&self) -> &DMatrix<f64> {
        &self.h
    }
    /// Number of completed updates.
    pub fn steps(&self) -> usize {
        self.steps
    }
    /// `(n, m, p)`: state, input and measurement dimensions.
    pub fn dims(&self) -> (usize, usize, usize) {
        (self.n, self.m, self.p)
    }
}

/// An EKF that owns its model (or a `&mut` to it, through the blanket impl).
#[derive(Debug, Clone)]
pub struct Ekf<M: DynamicsModel> {
    model: M,
    core: EkfCore<M::Memory>,
}

impl<M: DynamicsModel> Ekf<M> {
    /// A filter for `model` starting at `x0` with the configured `P_0`, `Q` and `R`.
    pub fn new(model: M, config: &EkfConfig, x0: &[f64]) -> Result<Self, FilterError> {
        let core = EkfCore::new(&model, config, x0)?;
        Ok(Ekf { model, core })
    }
    /// See [`EkfCore::predict`].
    pub fn predict(&mut self, u: &[f64]) -> Result<(), FilterError> {
        self.core.predict(&mut self.model, u)
    }
    /// See [`EkfCore::update`].
    pub fn update(&mut self, z: &[f64]) -> Result<StepStats, FilterError> {
        self.core.update(&self.model, z)
    }
    /// See [`EkfCore::step`].
    pub fn step(&mut self, u: &[f64], z: &[f64]) -> Result<StepStats, FilterError> {
        self.core.step(&mut self.model, u, z)
    }
    /// The filter state and workspace.
    pub fn core(&self) -> &EkfCore<M::Memory> {
        &self.core
    }
    /// Mutable filter state.
    pub fn core_mut(&mut self) -> &mut EkfCore<M::Memory> {
        &mut self.core
    }
    /// The model.
    pub fn model(&self) -> &M {
        &self.model
    }
    /// The model, mutably.
    pub fn model_mut(&mut self) -> &mut M {
        &mut self.model
    }
    /// The current estimate.
    pub fn state(&self) -> &[f64] {
        self.core.state()
    }
    /// The current covariance.
    pub fn covariance(&self) -> &DMatrix<f64> {
        self.core.covariance()
    }
    /// Gives the model back.
    pub fn into_model(self) -> M {
        self.model
    }
}
