//! Filter-side cost of one surrogate step at hidden size 64 (the ArmPi: 7 states, 4 commands):
//! plain-Rust step + exact Jacobian in f32 and f64, the FD Jacobian, and burn's own batch-1
//! single step measured in the same run, and four and five steps (a bank's observers at one time step)
//! one by one against one batched call. Ends with the ratio burn / plain.
//!
//! `cargo bench -p twinfault-learn --bench step`

#[path = "../tests/common/synthetic.rs"]
mod synthetic;

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::Criterion;
use twinfault_learn::surrogate::data::Normalization;
use twinfault_learn::{Real, StepRequest, Surrogate, SurrogateConfig};

fn surrogate() -> Surrogate {
    let data = synthetic::dataset(&[0], 4, 300, 5);
    let refs: Vec<_> = data.iter().collect();
    let norm = Normalization::fit(&refs, synthetic::DIAGNOSED);
    Surrogate::untrained(norm, &SurrogateConfig::default()).expect("default config")
}

/// The plain-Rust step in `T`: one step with and without the exact Jacobian, four one by one
/// and batched, and the FD Jacobian.
fn bench_step<T: Real>(c: &mut Criterion, s: &Surrogate) {
    let precision = std::any::type_name::<T>();
    let step = s.to_step::<T>();
    let x = s.normalization().state.mean.clone();
    let u = s.normalization().command.mean.clone();
    let n = x.len();
    let mut mem = step.initial_memory();
    let mut scratch = step.scratch();
    let mut next = vec![0.0; n];
    let mut dx = vec![0.0; n * n];
    for (name, jacobian) in [("step+jacobian", true), ("step", false)] {
        c.bench_function(&format!("{name} {precision} h64"), |b| {
            b.iter(|| {
                let dx = jacobian.then_some(dx.as_mut_slice());
                step.step_into(
                    &mut mem,
                    &mut scratch,
                    black_box(&x),
                    black_box(&u),
                    &mut next,
                    dx,
                    None,
                );
            })
        });
    }
    // A bank's observers at one time step (four; five, the augmented bank's): steps +
    // Jacobians one by one, then batched.
    for observers in [4, 5] {
        let mut mems = vec![step.initial_memory(); observers];
        let mut outs = vec![(vec![0.0; n], vec![0.0; n * n]); observers];
        c.bench_function(
            &format!("{observers} x step+jacobian one by one {precision} h64"),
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
            &format!("{observers} x step+jacobian batched {precision} h64"),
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
    }
    let mem0 = step.initial_memory();
    c.bench_function(&format!("step+fd jacobian {precision} h64"), |b| {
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

/// burn / plain from a plain in-process timer (median of 5 rounds), the plain step in `T`.
fn print_ratio<T: Real>(s: &Surrogate) {
    let t = s.time_step_us::<T>();
    println!(
        "{}: step+Jacobian {:.2} us, step {:.2} us, burn step {:.2} us: burn / plain = {:.1}x",
        std::any::type_name::<T>(),
        t.step_us,
        t.step_only_us,
        t.step_burn_us,
        t.step_burn_us / t.step_us
    );
}

fn main() {
    let s = surrogate();
    let x = s.normalization().state.mean.clone();
    let u = s.normalization().command.mean.clone();
    let mut c = Criterion::default()
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
        .configure_from_args();
    bench_step::<f32>(&mut c, &s);
    bench_step::<f64>(&mut c, &s);
    let mut burn = s.burn_stepper();
    c.bench_function("burn batch-1 step h64", |b| {
        b.iter(|| black_box(burn.step(black_box(&x), black_box(&u))))
    });
    c.final_summary();

    // The ratio, from a plain in-process timer in the same run (median of 5 rounds).
    print_ratio::<f32>(&s);
    print_ratio::<f64>(&s);
    let _ = Instant::now();
}
