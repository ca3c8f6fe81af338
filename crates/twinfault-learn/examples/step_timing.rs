//! Runs the plain-Rust step (+ exact Jacobian) at hidden size 64 many times, for CPU-time
//! measurements that a loaded machine does not distort: `perf stat -e task-clock` on
//! `cargo run --release --example step_timing -- f32 jacobian 1000000`.

#[path = "../tests/common/synthetic.rs"]
mod synthetic;

use std::hint::black_box;
use std::time::Instant;

use twinfault_learn::surrogate::data::Normalization;
use twinfault_learn::{Real, Surrogate, SurrogateConfig};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let f64 = args.first().is_some_and(|a| a == "f64");
    let jacobian = args.get(1).is_none_or(|a| a == "jacobian");
    let iters: usize = args
        .get(2)
        .and_then(|a| a.parse().ok())
        .unwrap_or(1_000_000);
    let data = synthetic::dataset(&[0], 4, 300, 5);
    let refs: Vec<_> = data.iter().collect();
    let norm = Normalization::fit(&refs, synthetic::DIAGNOSED);
    let s = Surrogate::untrained(norm, &SurrogateConfig::default()).expect("default config");
    if f64 {
        run::<f64>(&s, jacobian, iters);
    } else {
        run::<f32>(&s, jacobian, iters);
    }
}

/// `iters` steps in `T` (with the exact state Jacobian if `jacobian`) and their wall time.
fn run<T: Real>(s: &Surrogate, jacobian: bool, iters: usize) {
    let step = s.to_step::<T>();
    let x = s.normalization().state.mean.clone();
    let u = s.normalization().command.mean.clone();
    let n = x.len();
    let (mut next, mut dx) = (vec![0.0; n], vec![0.0; n * n]);
    let mut mem = step.initial_memory();
    let mut scratch = step.scratch();
    let t = Instant::now();
    for _ in 0..iters {
        let dx = if jacobian {
            Some(dx.as_mut_slice())
        } else {
            None
        };
        step.step_into(
            &mut mem,
            &mut scratch,
            black_box(&x),
            black_box(&u),
            &mut next,
            dx,
            None,
        );
    }
    println!(
        "{} jacobian={jacobian}: {:.3} us per step (wall)",
        std::any::type_name::<T>(),
        t.elapsed().as_secs_f64() * 1e6 / iters as f64
    );
}
