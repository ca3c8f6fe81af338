//! The surrogate: plain-Rust step against burn, Jacobians, save/load, determinism, and a short
//! training run on the synthetic stand-in for the twin.

mod common;

use common::synthetic::{self, DIAGNOSED};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use twinfault_learn::surrogate::Trainer;
use twinfault_learn::surrogate::data::{Normalization, commands, state_dim, states};
use twinfault_learn::{
    Real, StepRequest, Surrogate, SurrogateConfig, surrogate_metrics, train_surrogate,
};

fn small_config() -> SurrogateConfig {
    SurrogateConfig {
        hidden_size: 24,
        epochs: 2,
        batch_size: 4,
        rollout_steps: 20,
        quiet: true,
        ..Default::default()
    }
}

fn untrained(hidden: usize, layers: usize, seed: u64) -> Surrogate {
    let data = synthetic::dataset(&[0], 3, 200, 7);
    let refs: Vec<_> = data.iter().collect();
    let norm = Normalization::fit(&refs, DIAGNOSED);
    let config = SurrogateConfig {
        hidden_size: hidden,
        layers,
        seed,
        ..Default::default()
    };
    Surrogate::untrained(norm, &config).unwrap()
}

/// Random physical inputs around the training range.
fn random_inputs(s: &Surrogate, rng: &mut Xoshiro256PlusPlus) -> (Vec<f64>, Vec<f64>) {
    let norm = s.normalization();
    let draw = |m: &[f64], sd: &[f64], rng: &mut Xoshiro256PlusPlus| -> Vec<f64> {
        m.iter()
            .zip(sd)
            .map(|(m, s)| m + s * rng.random_range(-2.0..2.0))
            .collect()
    };
    let x = draw(&norm.state.mean, &norm.state.sd, rng);
    let u = draw(&norm.command.mean, &norm.command.sd, rng);
    (x, u)
}

/// The plain step in `T` of an untrained `layers`-layer surrogate stays within 1e-5 of burn's
/// forward over 25 steps.
fn check_plain_step_against_burn<T: Real>(layers: usize) {
    let s = untrained(64, layers, 3);
    let step = s.to_step::<T>();
    let mut burn = s.burn_stepper();
    let mut mem = step.initial_memory();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
    let mut worst = 0.0f64;
    let mut next = vec![0.0; step.state_dim()];
    for _ in 0..25 {
        let (x, u) = random_inputs(&s, &mut rng);
        let reference = burn.step(&x, &u);
        mem = step.step(&mem, &x, &u, &mut next);
        for (a, b) in next.iter().zip(&reference) {
            worst = worst.max((a - b).abs());
        }
    }
    assert!(
        worst < 1e-5,
        "{layers} layers {}: max |plain - burn| = {worst:e}",
        std::any::type_name::<T>()
    );
}

#[test]
fn plain_step_matches_burn_forward_over_several_steps() {
    check_plain_step_against_burn::<f64>(1);
    check_plain_step_against_burn::<f32>(1);
    check_plain_step_against_burn::<f64>(2);
}

#[test]
fn exact_jacobian_matches_finite_differences() {
    let s = untrained(64, 1, 5);
    let step = s.to_step::<f64>();
    let step32 = s.to_step::<f32>();
    let (n, m) = (step.state_dim(), step.input_dim());
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(2);
    let mut mem = step.initial_memory();
    let (mut xa, mut xb) = (vec![0.0; n], vec![0.0; n]);
    for trial in 0..10 {
        let (x, u) = random_inputs(&s, &mut rng);
        let (mut dx, mut dx_fd) = (vec![0.0; n * n], vec![0.0; n * n]);
        let (mut du, mut du_fd) = (vec![0.0; n * m], vec![0.0; n * m]);
        let exact = step.step_jacobian(&mem, &x, &u, &mut xa, &mut dx, Some(&mut du));
        let fd = step.step_jacobian_fd(
            &mem,
            &x,
            &u,
            &mut xb,
            &mut dx_fd,
            Some(&mut du_fd),
            // Larger than the default sqrt(eps): the outputs (~0.3 m or rad) carry a rounding
            // error of ~1e-16 each, which sqrt(eps) steps turn into ~1e-8 absolute Jacobian
            // error, 1e-4 of the smallest entries here.
            1e-6,
        );
        assert_eq!(exact, fd, "both advance the memory the same way");
        assert_eq!(xa, xb);
        for (name, a, b) in [("dx", &dx, &dx_fd), ("du", &du, &du_fd)] {
            let scale = a.iter().fold(0.0f64, |acc, v| acc.max(v.abs()));
            assert!(scale > 1e-6, "{name} is not trivially zero");
            for (i, (p, q)) in a.iter().zip(b.iter()).enumerate() {
                let tol = 1e-4 * p.abs().max(1e-2 * scale);
                assert!(
                    (p - q).abs() <= tol,
                    "trial {trial} {name}[{i}]: exact {p:e} vs FD {q:e}"
                );
            }
        }
        // Increment output: the state Jacobian is the identity plus the network's part.
        assert!((dx[0] - 1.0).abs() < 0.5);
        // The single-precision kernel's exact Jacobian agrees with the double-precision one.
        let (mut x32, mut dx32, mut du32) = (vec![0.0; n], vec![0.0; n * n], vec![0.0; n * m]);
        step32.step_jacobian(&mem, &x, &u, &mut x32, &mut dx32, Some(&mut du32));
        for (a, b) in dx.iter().zip(&dx32).chain(du.iter().zip(&du32)) {
            assert!((a - b).abs() < 1e-5, "f64 {a:e} vs f32 {b:e}");
        }
        mem = exact;
    }
}

#[test]
fn allocation_free_step_equals_the_allocating_one() {
    let s = untrained(32, 2, 9);
    let step = s.to_step::<f64>();
    let (n, m) = (step.state_dim(), step.input_dim());
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(4);
    let mut mem_a = step.initial_memory();
    let mut mem_b = step.initial_memory();
    let mut scratch = step.scratch();
    for _ in 0..5 {
        let (x, u) = random_inputs(&s, &mut rng);
        let (mut na, mut nb) = (vec![0.0; n], vec![0.0; n]);
        let (mut da, mut db) = (vec![0.0; n * n], vec![0.0; n * n]);
        let mut dua = vec![0.0; n * m];
        mem_a = step.step_jacobian(&mem_a, &x, &u, &mut na, &mut da, Some(&mut dua));
        step.step_into(
            &mut mem_b,
            &mut scratch,
            &x,
            &u,
            &mut nb,
            Some(&mut db),
            None,
        );
        assert_eq!(mem_a, mem_b);
        assert_eq!(na, nb);
        assert_eq!(da, db);
    }
}

type StepOutputs = (Vec<f64>, Vec<f64>, Vec<f64>);

fn output_bits(v: &[StepOutputs]) -> Vec<u64> {
    v.iter()
        .flat_map(|(a, b, c)| a.iter().chain(b).chain(c).map(|x| x.to_bits()))
        .collect()
}

/// Batches of 1..=13 (one group of up to six steps, then two and three groups of unequal sizes,
/// e.g. 7 = 4 + 3 and 13 = 5 + 4 + 4) of a `layers`-layer step in
/// `T`; requests with and without Jacobians; memories diverging over the steps.
fn check_batched_against_single<T: Real>(layers: usize) {
    let s = untrained(64, layers, 11);
    let step = s.to_step::<T>();
    let (n, m) = (step.state_dim(), step.input_dim());
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(21);
    let mut single = step.scratch();
    let mut batch = step.batch_scratch();
    for size in 1..=13 {
        let mut mem_a: Vec<_> = (0..size).map(|_| step.initial_memory()).collect();
        let mut mem_b = mem_a.clone();
        for _ in 0..4 {
            let inputs: Vec<_> = (0..size).map(|_| random_inputs(&s, &mut rng)).collect();
            let blank: StepOutputs = (vec![0.0; n], vec![0.0; n * n], vec![0.0; n * m]);
            let mut out_a = vec![blank; size];
            let mut out_b = out_a.clone();
            let wants = |o: usize| (o % 3 != 2, o.is_multiple_of(2));
            for (o, ((x, u), mem)) in inputs.iter().zip(&mut mem_a).enumerate() {
                let (xn, dx, du) = &mut out_a[o];
                let (want_dx, want_du) = wants(o);
                let dx = want_dx.then_some(&mut dx[..]);
                let du = (want_dx && want_du).then_some(&mut du[..]);
                step.step_into(mem, &mut single, x, u, xn, dx, du);
            }
            let mut requests: Vec<StepRequest<'_>> = inputs
                .iter()
                .zip(&mut mem_b)
                .zip(&mut out_b)
                .enumerate()
                .map(|(o, (((x, u), memory), (xn, dx, du)))| {
                    let (want_dx, want_du) = wants(o);
                    StepRequest {
                        memory,
                        x,
                        u,
                        x_next: xn,
                        dx: want_dx.then_some(&mut dx[..]),
                        du: (want_dx && want_du).then_some(&mut du[..]),
                    }
                })
                .collect();
            step.step_batch(&mut requests, &mut batch);
            drop(requests);
            assert_eq!(mem_a, mem_b, "memories, batch of {size}");
            assert_eq!(
                output_bits(&out_a),
                output_bits(&out_b),
                "outputs, batch of {size}"
            );
            assert!(out_a.iter().all(|(xn, _, _)| xn.iter().any(|v| *v != 0.0)));
        }
    }
}

#[test]
fn batched_steps_are_bit_identical_to_single_steps() {
    check_batched_against_single::<f32>(1);
    check_batched_against_single::<f32>(2);
    check_batched_against_single::<f64>(2);
}

#[test]
fn training_is_deterministic_and_reload_is_bit_identical() {
    let data = synthetic::dataset(&[0, 1], 6, 120, 1);
    let config = small_config();
    let (a, report_a) = train_surrogate(&data, DIAGNOSED, &config).unwrap();
    let (b, report_b) = train_surrogate(&data, DIAGNOSED, &config).unwrap();
    assert_eq!(
        report_a.train_trajectories + report_a.val_trajectories,
        6,
        "healthy only"
    );
    let bits = |r: &twinfault_learn::surrogate::TrainReport| -> Vec<u64> {
        r.history
            .iter()
            .flat_map(|e| [e.train_loss.to_bits(), e.val_loss.to_bits()])
            .collect()
    };
    assert_eq!(bits(&report_a), bits(&report_b), "same seed, same losses");

    let tr = &data[0];
    let x = states(tr, DIAGNOSED);
    let u = commands(tr, DIAGNOSED);
    let n = state_dim(DIAGNOSED);
    let run = |s: &Surrogate| s.to_step::<f64>().free_run(&x[..n], &u[DIAGNOSED..]);
    let to_bits = |v: Vec<f64>| v.into_iter().map(f64::to_bits).collect::<Vec<_>>();
    assert_eq!(to_bits(run(&a)), to_bits(run(&b)));

    let dir = tempfile::tempdir().unwrap();
    a.save(dir.path()).unwrap();
    let loaded = Surrogate::load(dir.path()).unwrap();
    assert_eq!(loaded.config(), a.config());
    assert_eq!(loaded.normalization(), a.normalization());
    assert_eq!(to_bits(run(&loaded)), to_bits(run(&a)));
    let (mut ba, mut bb) = (a.burn_stepper(), loaded.burn_stepper());
    for k in 1..20 {
        let (xk, uk) = (
            &x[(k - 1) * n..k * n],
            &u[k * DIAGNOSED..(k + 1) * DIAGNOSED],
        );
        assert_eq!(to_bits(ba.step(xk, uk)), to_bits(bb.step(xk, uk)));
    }
}

#[test]
fn threads_split_the_batch_and_sum_its_gradient() {
    // Two and three shares of a batch of 5 (shares of 3+2, 2+2+1): deterministic, and the same
    // training as one thread up to rounding (the shares' weighted gradients sum to the batch's).
    let data = synthetic::dataset(&[0], 12, 120, 3);
    let one = SurrogateConfig {
        batch_size: 5,
        ..small_config()
    };
    let (_, r1) = train_surrogate(&data, DIAGNOSED, &one).unwrap();
    for threads in [2, 3] {
        let config = SurrogateConfig {
            train_threads: threads,
            ..one.clone()
        };
        let (a, ra) = train_surrogate(&data, DIAGNOSED, &config).unwrap();
        let (_, rb) = train_surrogate(&data, DIAGNOSED, &config).unwrap();
        let losses = |r: &twinfault_learn::surrogate::TrainReport| -> Vec<f64> {
            r.history
                .iter()
                .flat_map(|e| [e.train_loss, e.val_loss])
                .collect()
        };
        assert_eq!(losses(&ra), losses(&rb), "{threads} threads: deterministic");
        for (x, y) in losses(&ra).iter().zip(losses(&r1)) {
            assert!(
                (x - y).abs() <= 1e-3 * y.abs(),
                "{threads} threads: {x} vs {y}"
            );
        }
        assert_eq!(a.config().train_threads, threads);
    }
    let bad = SurrogateConfig {
        train_threads: 0,
        ..small_config()
    };
    assert!(bad.check().is_err());
}

#[test]
fn the_hand_written_gradients_train_as_burn_does_and_save_like_it() {
    // The kernel trainer against burn's autodiff, one and two threads, two layers: the same
    // losses epoch by epoch up to rounding, deterministic, and a model that saves, loads and
    // predicts like burn's up to that rounding; the trainer is saved with the model.
    let data = synthetic::dataset(&[0], 10, 150, 4);
    for (threads, layers) in [(1, 1), (2, 2)] {
        let burn = SurrogateConfig {
            batch_size: 4,
            epochs: 3,
            layers,
            train_threads: threads,
            ..small_config()
        };
        let kernel = SurrogateConfig {
            trainer: Trainer::Kernel,
            ..burn.clone()
        };
        let (sb, rb) = train_surrogate(&data, DIAGNOSED, &burn).unwrap();
        let (sk, rk) = train_surrogate(&data, DIAGNOSED, &kernel).unwrap();
        let (_, again) = train_surrogate(&data, DIAGNOSED, &kernel).unwrap();
        let losses = |r: &twinfault_learn::surrogate::TrainReport| -> Vec<f64> {
            r.history
                .iter()
                .flat_map(|e| {
                    [
                        e.train_one_step,
                        e.train_rollout,
                        e.val_one_step,
                        e.val_rollout,
                    ]
                })
                .collect()
        };
        assert_eq!(losses(&rk), losses(&again), "deterministic");
        assert_ne!(losses(&rk), losses(&rb), "its own rounding");
        for (k, b) in losses(&rk).iter().zip(losses(&rb)) {
            assert!(
                (k - b).abs() <= 1e-3 * b.abs(),
                "{threads} threads, {layers} layers: {k} vs {b}"
            );
        }
        assert_eq!(rk.best_epoch, rb.best_epoch);

        let dir = tempfile::tempdir().unwrap();
        sk.save(dir.path()).unwrap();
        let loaded = Surrogate::load(dir.path()).unwrap();
        assert_eq!(loaded.config().trainer, Trainer::Kernel);
        let (a, b, c) = (
            loaded.to_step::<f64>(),
            sk.to_step::<f64>(),
            sb.to_step::<f64>(),
        );
        let (mut ma, mut mb, mut mc) = (a.initial_memory(), b.initial_memory(), c.initial_memory());
        let norm = sk.normalization();
        let (x, u) = (norm.state.mean.clone(), norm.command.mean.clone());
        let mut worst = 0.0f64;
        let n = x.len();
        let (mut ya, mut yb, mut yc) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        for _ in 0..20 {
            ma = a.step(&ma, &x, &u, &mut ya);
            mb = b.step(&mb, &x, &u, &mut yb);
            mc = c.step(&mc, &x, &u, &mut yc);
            assert_eq!(ya, yb, "the loaded model is the trained one");
            for ((p, q), sd) in ya.iter().zip(&yc).zip(&norm.state.sd) {
                worst = worst.max((p - q).abs() / sd);
            }
        }
        assert!(worst < 1e-3, "kernel against burn model: {worst} sd");
    }
}

#[test]
fn an_annealed_rate_trains_the_first_epoch_as_the_constant_one_and_then_departs() {
    let data = synthetic::dataset(&[0], 8, 120, 5);
    let constant = SurrogateConfig {
        epochs: 3,
        patience: 10,
        ..small_config()
    };
    let annealed = SurrogateConfig {
        final_lr_fraction: 0.1,
        ..constant.clone()
    };
    let (_, rc) = train_surrogate(&data, DIAGNOSED, &constant).unwrap();
    let (a, ra) = train_surrogate(&data, DIAGNOSED, &annealed).unwrap();
    let bits =
        |e: &twinfault_learn::surrogate::EpochStats| [e.train_loss, e.val_loss].map(f64::to_bits);
    assert_eq!(
        bits(&ra.history[0]),
        bits(&rc.history[0]),
        "epoch 1 runs at the full rate"
    );
    for epoch in 1..3 {
        assert_ne!(
            bits(&ra.history[epoch]),
            bits(&rc.history[epoch]),
            "epoch {}",
            epoch + 1
        );
    }
    assert_eq!(a.config().final_lr_fraction, 0.1, "saved with the model");
}

#[test]
fn trained_surrogate_beats_the_hold_baseline_on_synthetic_data() {
    let train = synthetic::dataset(&[0], 48, 400, 21);
    let test = synthetic::dataset(&[0], 6, 400, 99);
    let config = SurrogateConfig {
        hidden_size: 32,
        epochs: 15,
        batch_size: 16,
        rollout_steps: 50,
        learning_rate: 0.005,
        quiet: true,
        ..Default::default()
    };
    let (s, report) = train_surrogate(&train, DIAGNOSED, &config).unwrap();
    let first = report.history[0].val_loss;
    assert!(
        report.best_val_loss < 0.5 * first,
        "validation loss fell: {first} -> {}",
        report.best_val_loss
    );
    let metrics = surrogate_metrics(&s.to_step::<f64>(), &test, 10.0).unwrap();
    // Hold baseline: predict x_k = x_{k-1} (one step) / x_k = x_0 (free run).
    let n = state_dim(DIAGNOSED);
    let (mut one, mut free, mut count) = (0.0, 0.0, 0usize);
    for tr in &test {
        let x = states(tr, DIAGNOSED);
        for k in 1..tr.steps() {
            one += (0..3)
                .map(|j| (x[k * n + j] - x[(k - 1) * n + j]).powi(2))
                .sum::<f64>();
            free += (0..3).map(|j| (x[k * n + j] - x[j]).powi(2)).sum::<f64>();
            count += 1;
        }
    }
    let (hold_one, hold_free) = (
        1e3 * (one / count as f64).sqrt(),
        1e3 * (free / count as f64).sqrt(),
    );
    assert!(
        metrics.one_step_rmse_mm < 0.5 * hold_one,
        "one-step {:.3} mm vs hold {hold_one:.3} mm",
        metrics.one_step_rmse_mm
    );
    assert!(
        metrics.free_run_rmse_mm < 0.5 * hold_free,
        "free run {:.3} mm vs hold {hold_free:.3} mm",
        metrics.free_run_rmse_mm
    );
}

#[test]
fn no_healthy_trajectories_is_a_data_error() {
    let data = synthetic::dataset(&[1, 2], 2, 60, 3);
    let err = train_surrogate(&data, DIAGNOSED, &small_config()).unwrap_err();
    assert!(err.to_string().contains("healthy"), "{err}");
}
