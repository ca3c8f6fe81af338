//! Trains the surrogate on synthetic healthy trajectories (the stand-in for the twin in
//! `tests/common/synthetic.rs`) and prints timing and accuracy.
//!
//! `cargo run -p twinfault-learn --release --example train_surrogate -- [key=value ...]` with keys
//! `trajectories` (default 400), `steps` (1000), `test` (40), any [`SurrogateConfig`] field given
//! as JSON (e.g. `epochs=5 hidden_size=32 output="absolute"`), and `save=DIR`.

#[path = "../tests/common/synthetic.rs"]
mod synthetic;

use std::time::Instant;

use twinfault_data::Trajectory;
use twinfault_learn::{Real, Surrogate, SurrogateConfig, surrogate_metrics, train_surrogate};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut trajectories = 400usize;
    let mut steps = 1000usize;
    let mut test = 40usize;
    let mut save = None;
    let mut overrides = serde_json::Map::new();
    for arg in std::env::args().skip(1) {
        let (k, v) = arg
            .split_once('=')
            .ok_or(format!("expected key=value, got {arg}"))?;
        match k {
            "trajectories" => trajectories = v.parse()?,
            "steps" => steps = v.parse()?,
            "test" => test = v.parse()?,
            "save" => save = Some(std::path::PathBuf::from(v)),
            _ => {
                let value = serde_json::from_str(v).unwrap_or(serde_json::Value::String(v.into()));
                overrides.insert(k.into(), value);
            }
        }
    }
    let config: SurrogateConfig = serde_json::from_value(serde_json::Value::Object(overrides))?;
    let t = Instant::now();
    let train = synthetic::dataset(&[0], trajectories, steps, 1);
    let held_out = synthetic::dataset(&[0], test, steps, 2);
    println!(
        "generated {} + {} trajectories in {:.1} s",
        train.len(),
        held_out.len(),
        t.elapsed().as_secs_f64()
    );
    let (surrogate, report) = train_surrogate(&train, synthetic::DIAGNOSED, &config)?;
    for e in &report.history {
        println!(
            "epoch {:3} train {:.5} (1-step {:.5} rollout {:.5}) val {:.5} (1-step {:.5} rollout {:.5}) {:.1} s",
            e.epoch,
            e.train_loss,
            e.train_one_step,
            e.train_rollout,
            e.val_loss,
            e.val_one_step,
            e.val_rollout,
            e.elapsed_s
        );
    }
    println!(
        "trained {} epochs ({:?}) in {:.1} s, best epoch {} val {:.5}",
        report.epochs_run, report.stopped, report.seconds, report.best_epoch, report.best_val_loss
    );
    report_step::<f64>(&surrogate, &held_out)?;
    report_step::<f32>(&surrogate, &held_out)?;
    if let Some(dir) = save {
        surrogate.save(&dir)?;
        println!("saved to {}", dir.display());
    }
    Ok(())
}

/// Held-out accuracy and step cost of the plain-Rust step in `T`.
fn report_step<T: Real>(
    surrogate: &Surrogate,
    held_out: &[Trajectory],
) -> Result<(), Box<dyn std::error::Error>> {
    let precision = std::any::type_name::<T>();
    let m = surrogate_metrics(&surrogate.to_step::<T>(), held_out, 10.0)?;
    println!(
        "{precision}: one-step RMSE {:.3} mm, free-run RMSE {:.3} mm over {} held-out trajectories",
        m.one_step_rmse_mm, m.free_run_rmse_mm, m.trajectories
    );
    let timing = surrogate.time_step_us::<T>();
    println!(
        "{precision}: step+Jacobian {:.2} us, step {:.2} us, burn step {:.1} us",
        timing.step_us, timing.step_only_us, timing.step_burn_us
    );
    Ok(())
}
