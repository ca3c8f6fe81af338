//! Analytic toy systems shared by the integration tests.
#![allow(dead_code)]
// Index loops read like the maths here.
#![allow(clippy::needless_range_loop)]

use nalgebra::{DMatrix, DVector};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, StandardNormal};
use twinfault_filter::DynamicsModel;

pub fn rng(seed: u64) -> StdRng {
    StdRng::seed_from_u64(seed)
}

pub fn randn(rng: &mut StdRng) -> f64 {
    StandardNormal.sample(rng)
}

/// A sample of N(0, cov) through the Cholesky factor of `cov`.
pub fn gaussian(rng: &mut StdRng, cov: &DMatrix<f64>) -> DVector<f64> {
    let l = cov.clone().cholesky().expect("covariance must be PD").l();
    let w = DVector::from_fn(cov.nrows(), |_, _| randn(rng));
    l * w
}

/// `x_k = A x_{k-1} + B u_k`, `z = H x`; exact Jacobians when `exact`.
#[derive(Debug, Clone)]
pub struct Linear {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub h: DMatrix<f64>,
    pub exact: bool,
}

impl DynamicsModel for Linear {
    type Memory = ();
    fn state_dim(&self) -> usize {
        self.a.nrows()
    }
    fn input_dim(&self) -> usize {
        self.b.ncols()
    }
    fn measurement_dim(&self) -> usize {
        self.h.nrows()
    }
    fn initial_memory(&self) {}
    fn transition(&mut self, _: &(), x: &[f64], u: &[f64], x_next: &mut [f64]) {
        let n = self.a.nrows();
        for i in 0..n {
            let mut s = 0.0;
            for j in 0..n {
                s += self.a[(i, j)] * x[j];
            }
            for (j, uj) in u.iter().enumerate() {
                s += self.b[(i, j)] * uj;
            }
            x_next[i] = s;
        }
    }
    fn transition_jacobian(
        &mut self,
        m: &(),
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
        dx: &mut DMatrix<f64>,
        du: Option<&mut DMatrix<f64>>,
    ) -> Option<()> {
        if !self.exact {
            return None;
        }
        self.transition(m, x, u, x_next);
        dx.copy_from(&self.a);
        if let Some(du) = du {
            du.copy_from(&self.b);
        }
        Some(())
    }
    fn measure(&self, x: &[f64], z: &mut [f64]) {
        for (i, zi) in z.iter_mut().enumerate() {
            *zi = (0..x.len()).map(|j| self.h[(i, j)] * x[j]).sum();
        }
    }
    fn measure_jacobian(&self, _x: &[f64], h: &mut DMatrix<f64>) -> bool {
        if self.exact {
            h.copy_from(&self.h);
        }
        self.exact
    }
}

/// Damped pendulum, explicit Euler with step `dt`, torque input, measured angle.
/// State `(θ, ω)`: `θ⁺ = θ + dt ω`, `ω⁺ = ω + dt (−(g/l) sin θ − c ω + u)`.
#[derive(Debug, Clone)]
pub struct Pendulum {
    pub dt: f64,
    pub g_over_l: f64,
    pub damping: f64,
    pub exact: bool,
}

impl Pendulum {
    pub fn new(exact: bool) -> Self {
        Pendulum {
            dt: 0.01,
            g_over_l: 9.81,
            damping: 0.2,
            exact,
        }
    }
}

impl DynamicsModel for Pendulum {
    type Memory = ();
    fn state_dim(&self) -> usize {
        2
    }
    fn input_dim(&self) -> usize {
        1
    }
    fn measurement_dim(&self) -> usize {
        1
    }
    fn initial_memory(&self) {}
    fn transition(&mut self, _: &(), x: &[f64], u: &[f64], x_next: &mut [f64]) {
        let (th, om) = (x[0], x[1]);
        x_next[0] = th + self.dt * om;
        x_next[1] = om + self.dt * (-self.g_over_l * th.sin() - self.damping * om + u[0]);
    }
    fn transition_jacobian(
        &mut self,
        m: &(),
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
        dx: &mut DMatrix<f64>,
        du: Option<&mut DMatrix<f64>>,
    ) -> Option<()> {
        if !self.exact {
            return None;
        }
        self.transition(m, x, u, x_next);
        dx[(0, 0)] = 1.0;
        dx[(0, 1)] = self.dt;
        dx[(1, 0)] = -self.dt * self.g_over_l * x[0].cos();
        dx[(1, 1)] = 1.0 - self.dt * self.damping;
        if let Some(du) = du {
            du[(0, 0)] = 0.0;
            du[(1, 0)] = self.dt;
        }
        Some(())
    }
    fn measure(&self, x: &[f64], z: &mut [f64]) {
        z[0] = x[0];
    }
    fn measure_jacobian(&self, _x: &[f64], h: &mut DMatrix<f64>) -> bool {
        h[(0, 0)] = 1.0;
        h[(0, 1)] = 0.0;
        self.exact
    }
}

/// Three first-order servo joints `q_k = q_{k-1} + a (u_k − q_{k-1})` of a planar 3-link arm,
/// measured at the end point `(x, y)`.
#[derive(Debug, Clone)]
pub struct ServoArm {
    pub a: f64,
    pub links: [f64; 3],
    pub exact: bool,
}

impl ServoArm {
    pub fn new(exact: bool) -> Self {
        ServoArm {
            a: 0.1,
            links: [1.0, 0.8, 0.6],
            exact,
        }
    }

    pub fn end_point(&self, q: &[f64]) -> [f64; 2] {
        let mut angle = 0.0;
        let (mut x, mut y) = (0.0, 0.0);
        for (l, qi) in self.links.iter().zip(q) {
            angle += qi;
            x += l * angle.cos();
            y += l * angle.sin();
        }
        [x, y]
    }
}

impl DynamicsModel for ServoArm {
    type Memory = ();
    fn state_dim(&self) -> usize {
        3
    }
    fn input_dim(&self) -> usize {
        3
    }
    fn measurement_dim(&self) -> usize {
        2
    }
    fn initial_memory(&self) {}
    fn transition(&mut self, _: &(), x: &[f64], u: &[f64], x_next: &mut [f64]) {
        for i in 0..3 {
            x_next[i] = x[i] + self.a * (u[i] - x[i]);
        }
    }
    fn transition_jacobian(
        &mut self,
        m: &(),
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
        dx: &mut DMatrix<f64>,
        du: Option<&mut DMatrix<f64>>,
    ) -> Option<()> {
        if !self.exact {
            return None;
        }
        self.transition(m, x, u, x_next);
        dx.fill_with_identity();
        *dx *= 1.0 - self.a;
        if let Some(du) = du {
            du.fill_with_identity();
            *du *= self.a;
        }
        Some(())
    }
    fn measure(&self, x: &[f64], z: &mut [f64]) {
        let p = self.end_point(x);
        z.copy_from_slice(&p);
    }
    fn measure_jacobian(&self, x: &[f64], h: &mut DMatrix<f64>) -> bool {
        if !self.exact {
            return false;
        }
        // ∂(x, y)/∂q_i = sum over links j ≥ i of (−l_j sin φ_j, l_j cos φ_j).
        let mut phi = [0.0; 3];
        let mut angle = 0.0;
        for i in 0..3 {
            angle += x[i];
            phi[i] = angle;
        }
        for i in 0..3 {
            let (mut dxi, mut dyi) = (0.0, 0.0);
            for j in i..3 {
                dxi -= self.links[j] * phi[j].sin();
                dyi += self.links[j] * phi[j].cos();
            }
            h[(0, i)] = dxi;
            h[(1, i)] = dyi;
        }
        true
    }
}

/// `ServoArm` with input `input` replaced by `value` from its `from`-th transition on.
pub struct HeldFrom {
    pub inner: ServoArm,
    pub input: usize,
    pub from: usize,
    pub value: f64,
    pub calls: usize,
}

impl HeldFrom {
    /// `u` with the held input from the `from`-th transition on.
    fn held(&self, u: &[f64]) -> Vec<f64> {
        let mut held = u.to_vec();
        if self.calls >= self.from {
            held[self.input] = self.value;
        }
        held
    }
}

impl DynamicsModel for HeldFrom {
    type Memory = ();
    fn state_dim(&self) -> usize {
        3
    }
    fn input_dim(&self) -> usize {
        3
    }
    fn measurement_dim(&self) -> usize {
        2
    }
    fn initial_memory(&self) {}
    fn transition(&mut self, m: &(), x: &[f64], u: &[f64], x_next: &mut [f64]) {
        let held = self.held(u);
        self.inner.transition(m, x, &held, x_next)
    }
    fn transition_jacobian(
        &mut self,
        m: &(),
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
        dx: &mut DMatrix<f64>,
        du: Option<&mut DMatrix<f64>>,
    ) -> Option<()> {
        let held = self.held(u);
        self.calls += 1;
        self.inner.transition_jacobian(m, x, &held, x_next, dx, du)
    }
    fn measure(&self, x: &[f64], z: &mut [f64]) {
        self.inner.measure(x, z)
    }
    fn measure_jacobian(&self, x: &[f64], h: &mut DMatrix<f64>) -> bool {
        self.inner.measure_jacobian(x, h)
    }
}
