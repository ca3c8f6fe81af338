//! Filter-side cost of one surrogate step at hidden size 64 (the ArmPi: 7 states, 4 commands):
//! plain-Rust step + exact Jacobian in f32 and f64, the FD Jacobian, and burn's own batch-1
//! single step measured in the same run, and four steps (a bank's observers at one time step)
//! one by one against one batched call. Ends with the ratio burn / plain.
//!
//! `cargo bench -p twinfault-learn --bench step`

#[path = "../tests/common/synthetic.rs"]
mod synthetic;

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::Criterion;
use twinfault_learn::surrogate::data::Normalization;
use twinfault_learn::{Precision, StepRequest, Surrogate, SurrogateConfig};

fn surrogate() -> Surrogate {
    let data = synthetic::dataset(&[0], 4, 300, 5);
    let refs: Vec<_> = data.iter().collect();
    let norm = Normalization::fit(&refs, synthetic::DIAGNOSED);
    Surrogate::untrained(norm, &SurrogateConfig::default()).expect("default config")
}

fn main() {
    let s = surrogate();
    let x = s.normalization().state.mean.clone();
    let u = s.normalization().command.mean.clone();
    let n = x.len();
    let mut c = Criterion::default()
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
        .configure_from_args();
    for precision in [Precision::F32, Precision::F64] {
        let step = s.to_step(precision);
        let mut mem = step.initial_memory();
        let mut scratch = step.scratch();
        let mut next = vec![0.0; n];
        let mut dx = vec![0.0; n * n];
        c.bench_function(&format!("step+jacobian {precision:?} h64"), |b| {
            b.iter(|| {
                step.step_into(
                    &mut mem,
                    &mut scratch,
                    black_box(&x),
                    black_box(&u),
                    &mut next,
                    Some(&mut dx),
                    None,
                );
            })
        });
        c.bench_function(&format!("step {precision:?} h64"), |b| {
            b.iter(|| {
                step.step_into(
                    &mut mem,
                    &mut scratch,
                    black_box(&x),
                    black_box(&u),
                    &mut next,
                    None,
                    None,
                );
            })
        });
        // A bank's observers at one time step: four steps + Jacobians one by one, then batched.
        let mut mems = vec![step.initial_memory(); 4];
        let mut outs = vec![(vec![0.0; n], vec![0.0; n * n]); 4];
        c.bench_function(
            &format!("4 x step+jacobian one by one {precision:?} h64"),
            |b| {
                b.iter(|| {
                    for (mem, (next, dx)) in mems.iter_mut().zip(&mut outs) {
                        step.step_into(
                            mem,
                            &mut scratch,
                            black_box(&x),
                            black_box(&u),
                            next,
                            Some(dx),
                            None,
                        );
                    }
                })
            },
        );
        let mut batch = step.batch_scratch();
        c.bench_function(
            &format!("4 x step+jacobian batched {precision:?} h64"),
            |b| {
                b.iter(|| {
                    let mut requests: Vec<StepRequest<'_>> = mems
                        .iter_mut()
                        .zip(&mut outs)
                        .map(|(memory, (next, dx))| StepRequest {
                            memory,
                            x: black_box(&x),
                            u: black_box(&u),
                            x_next: next,
                            dx: Some(dx),
                            du: None,
                        })
                        .collect();
                    step.step_batch(&mut requests, &mut batch);
                })
            },
        );
        let mem0 = step.initial_memory();
        c.bench_function(&format!("step+fd jacobian {precision:?} h64"), |b| {
            b.iter(|| {
                black_box(step.step_jacobian_fd(
                    &mem0,
                    &x,
                    &u,
                    &mut next,
                    &mut dx,
                    None,
                    step.default_fd_step(),
                ))
            })
        });
    }
    let mut burn = s.burn_stepper();
    c.bench_function("burn batch-1 step h64", |b| {
        b.iter(|| black_box(burn.step(black_box(&x), black_box(&u))))
    });
    c.final_summary();

    // The ratio, from a plain in-process timer in the same run (median of 5 rounds).
    for precision in [Precision::F32, Precision::F64] {
        let t = s.time_step_us(precision);
        println!(
            "{precision:?}: step+Jacobian {:.2} us, step {:.2} us, burn step {:.2} us: burn / plain = {:.1}x",
            t.step_us,
            t.step_only_us,
            t.step_burn_us,
            t.step_burn_us / t.step_us
        );
    }
    let _ = Instant::now();
}
