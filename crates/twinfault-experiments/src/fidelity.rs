//! Twin fidelity: the commands of the healthy real runs replayed in the twin (nominal physics, no
//! noise), compared with what the robot measured. A measurement of the sim-to-real gap — nothing
//! is fitted to it.

use twinfault_data::{Condition, Dataset};
use twinfault_twin::replay;

use crate::config::Experiment;
pub use twinfault_results::{Fidelity, FidelityRow, FidelityTrace};

/// Replays every healthy run of `real` in the twin and measures the gap.
pub fn fidelity(exp: &Experiment, real: &Dataset) -> Fidelity {
    let m = exp.diagnosed();
    let n = exp.robot.dof();
    let mut twin = exp.config.twin.clone();
    twin.noise.xyz_std = 0.0;
    twin.noise.quantize = false;
    let healthy: Vec<_> = real
        .trajectories
        .iter()
        .filter(|t| t.label == Condition::Healthy.id(m))
        .collect();
    let mut runs = Vec::new();
    let mut joint_sse = vec![0.0; m];
    let mut xyz_sse = 0.0;
    let mut count = 0usize;
    let mut example = FidelityTrace::default();
    for (r, tr) in healthy.iter().enumerate() {
        let pos = replay(&exp.robot, &twin, &tr.cmd, tr.pos_at(0));
        let steps = tr.steps();
        let mut js = vec![0.0; m];
        let mut xs = 0.0;
        let mut twin_xyz = Vec::with_capacity(steps);
        for k in 0..steps {
            let q = &pos[k * n..(k + 1) * n];
            for j in 0..m {
                js[j] += (q[j] - tr.pos_at(k)[j]).powi(2);
            }
            let p = exp.robot.end_effector(q);
            let d = [p.x - tr.xyz[k][0], p.y - tr.xyz[k][1], p.z - tr.xyz[k][2]];
            xs += d.iter().map(|v| v * v).sum::<f64>();
            twin_xyz.push([p.x, p.y, p.z]);
        }
        for j in 0..m {
            joint_sse[j] += js[j];
        }
        xyz_sse += xs;
        count += steps;
        runs.push(FidelityRow {
            trajectory: tr.id,
            joint_rmse_deg: js
                .iter()
                .map(|s| (s / steps as f64).sqrt().to_degrees())
                .collect(),
            xyz_rmse_mm: (xs / steps as f64).sqrt() * 1e3,
        });
        if r == 0 {
            let col = |v: &[f64], j: usize| (0..steps).map(|k| v[k * n + j]).collect::<Vec<f64>>();
            example = FidelityTrace {
                trajectory: tr.id,
                t: tr.t.clone(),
                real_joints: (0..m).map(|j| tr.pos_column(j)).collect(),
                twin_joints: (0..m).map(|j| col(&pos, j)).collect(),
                commands: (0..m).map(|j| tr.cmd_column(j)).collect(),
                real_xyz: tr.xyz.clone(),
                twin_xyz,
            };
        }
    }
    let denom = count.max(1) as f64;
    Fidelity {
        runs,
        joint_rmse_deg: joint_sse
            .iter()
            .map(|s| (s / denom).sqrt().to_degrees())
            .collect(),
        xyz_rmse_mm: (xyz_sse / denom).sqrt() * 1e3,
        example,
    }
}
