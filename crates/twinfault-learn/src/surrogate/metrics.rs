//! Accuracy and speed figures of a surrogate, as the experiment's `metrics.json` carries them.

use std::time::Instant;

use serde::{Deserialize, Serialize};
use twinfault_data::Trajectory;

use crate::error::LearnError;
use crate::kernel::Real;
use crate::surrogate::data::{check_trajectories, commands, state_dim, states};
use crate::surrogate::inference::SurrogateStep;
use crate::surrogate::model::Surrogate;

/// End-effector errors of a surrogate on a set of trajectories.
///
/// Both RMSEs pool every predicted step of every trajectory: `sqrt(mean ||p_hat - p||^2)` with
/// `p` the end-effector position (x, y, z), in millimetres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SurrogateMetrics {
    /// Teacher-forced one-step prediction (true previous state in, memory carried along).
    pub one_step_rmse_mm: f64,
    /// Free run from the true state at step 0 over the first `free_run_horizon_s` seconds,
    /// driven by the commands only.
    pub free_run_rmse_mm: f64,
    /// The free-run horizon (s).
    pub free_run_horizon_s: f64,
    /// Trajectories evaluated.
    pub trajectories: usize,
}

/// One-step and free-run end-effector RMSE of `step` on `trajectories` (free run over the first
/// `horizon_s` seconds of each, 10 s in the paper).
pub fn surrogate_metrics<T: Real>(
    step: &SurrogateStep<T>,
    trajectories: &[Trajectory],
    horizon_s: f64,
) -> Result<SurrogateMetrics, LearnError> {
    let m = step.input_dim();
    let n = state_dim(m);
    let refs: Vec<&Trajectory> = trajectories.iter().collect();
    check_trajectories(&refs, m, 2)?;
    if refs.is_empty() {
        return Err(LearnError::Data {
            problem: "no trajectories to evaluate".into(),
        });
    }
    let (mut one_sq, mut one_count, mut free_sq, mut free_count) = (0.0, 0usize, 0.0, 0usize);
    for tr in &refs {
        let x = states(tr, m);
        let u = commands(tr, m);
        let pred = step.one_step(&x, &u);
        for (p, t) in pred.chunks_exact(n).zip(x.chunks_exact(n).skip(1)) {
            one_sq += (0..3).map(|j| (p[j] - t[j]).powi(2)).sum::<f64>();
            one_count += 1;
        }
        let t0 = tr.t[0];
        let horizon =
            tr.t.iter()
                .take_while(|&&t| t - t0 <= horizon_s + 1e-9)
                .count();
        let free = step.free_run(&x[..n], &u[m..horizon * m]);
        for (p, t) in free.chunks_exact(n).zip(x.chunks_exact(n).skip(1)) {
            free_sq += (0..3).map(|j| (p[j] - t[j]).powi(2)).sum::<f64>();
            free_count += 1;
        }
    }
    Ok(SurrogateMetrics {
        one_step_rmse_mm: 1e3 * (one_sq / one_count.max(1) as f64).sqrt(),
        free_run_rmse_mm: 1e3 * (free_sq / free_count.max(1) as f64).sqrt(),
        free_run_horizon_s: horizon_s,
        trajectories: refs.len(),
    })
}

/// Per-call cost of one surrogate step, microseconds, on the calling thread.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepTiming {
    /// Plain-Rust step plus the exact state Jacobian ([`SurrogateStep::step_into`], allocation
    /// free): `surrogate.step_us`.
    pub step_us: f64,
    /// Plain-Rust step alone.
    pub step_only_us: f64,
    /// burn's forward for one step at batch 1, host -> tensor -> host: `surrogate.step_burn_us`.
    pub step_burn_us: f64,
}

impl Surrogate {
    /// Times the plain-Rust step (with and without the exact Jacobian, in `T`) and burn's
    /// batch-1 step with a small in-process timer (median of 5 rounds): `time_step_us::<f32>()`.
    pub fn time_step_us<T: Real>(&self) -> StepTiming {
        let step = self.to_step::<T>();
        let (n, m) = (step.state_dim(), step.input_dim());
        let x: Vec<f64> = self.norm.state.mean.clone();
        let u: Vec<f64> = self.norm.command.mean.clone();
        let mut next = vec![0.0; n];
        let mut dx = vec![0.0; n * n];
        let median = |mut f: Box<dyn FnMut() -> f64 + '_>| {
            let mut v: Vec<f64> = (0..5).map(|_| f()).collect();
            v.sort_by(f64::total_cmp);
            v[2]
        };
        let per_call = |iters: usize, mut body: Box<dyn FnMut() + '_>| {
            let t = Instant::now();
            for _ in 0..iters {
                body();
            }
            t.elapsed().as_secs_f64() * 1e6 / iters as f64
        };
        let mut mem = step.initial_memory();
        let mut scratch = step.scratch();
        let step_us = median(Box::new(|| {
            per_call(
                2000,
                Box::new(|| {
                    step.step_into(
                        &mut mem,
                        &mut scratch,
                        &x,
                        &u,
                        &mut next,
                        Some(&mut dx),
                        None,
                    )
                }),
            )
        }));
        let step_only_us = median(Box::new(|| {
            per_call(
                2000,
                Box::new(|| step.step_into(&mut mem, &mut scratch, &x, &u, &mut next, None, None)),
            )
        }));
        let mut burn = self.burn_stepper();
        let step_burn_us = median(Box::new(|| {
            per_call(
                200,
                Box::new(|| {
                    std::hint::black_box(burn.step(&x, &u));
                }),
            )
        }));
        let _ = m;
        StepTiming {
            step_us,
            step_only_us,
            step_burn_us,
        }
    }
}
