//! `GlitchPolicy::Group` against the research group's own processed test files: ten of their 50
//! real-robot test trajectories (labels 0–4), copied unchanged into `tests/data/group_processed/`
//! (see the README there). Columns 1–3 are the end-effector x, y, z (m) of the commands, columns
//! 4–6 that of the measured, possibly frozen, joint positions; `<label>_run<i>.csv` is run `i`
//! (1-based) of that label.
//!
//! The import must reproduce both to the precision of the files (nine or ten significant digits,
//! i.e. well under a micrometre), including every glitch spike and the frozen motor of the eight
//! stuck runs. Before the group's sampling grid (`linspace` over the 10 s, step 10/999 s) and
//! freeze index (MATLAB 50 = 0-based step 49) were adopted, the realized trajectories differed by
//! medians of 0.04–4.6 mm per run and by up to 7 mm away from glitches.

use std::path::{Path, PathBuf};

use twinfault_data::{GlitchPolicy, RecordingLayout, import_armpi};
use twinfault_robot::{ChainSpec, RobotModel};

/// The largest end-effector difference allowed at any step of any file, mm (10 nm). The files
/// round each coordinate to about 1e-9 m, so an exact reproduction differs by under 1e-6 mm.
const TOLERANCE_MM: f64 = 1e-5;

/// The fixtures: (file stem, label, run 1-based).
const FILES: [(&str, u8, usize); 10] = [
    ("healthy_run1", 0, 1),
    ("healthy_run2", 0, 2),
    ("motor_1_stuck_run1", 1, 1),
    ("motor_1_stuck_run3", 1, 3),
    ("motor_2_stuck_run1", 2, 1),
    ("motor_2_stuck_run8", 2, 8),
    ("motor_3_stuck_run3", 3, 3),
    ("motor_3_stuck_run9", 3, 9),
    ("motor_4_stuck_run1", 4, 1),
    ("motor_4_stuck_run5", 4, 5),
];

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn robot() -> RobotModel {
    let spec = ChainSpec {
        actuated: (1..=5).map(|j| format!("joint{j}")).collect(),
        end_effector: "gripper_base".into(),
    };
    RobotModel::from_urdf_file(repo().join("robots/armpi_fpv/armpi_fpv.urdf"), &spec)
        .expect("the shipped URDF loads")
}

/// The six columns of one of the group's files, one row per step.
fn group_file(stem: &str) -> Vec<[f64; 6]> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/group_processed")
        .join(format!("{stem}.csv"));
    let fail = |e: csv::Error| -> ! { panic!("{}: {e}", path.display()) };
    // Header cells exactly as the group wrote them, value cells trimmed.
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::Fields)
        .from_path(&path)
        .unwrap_or_else(|e| fail(e));
    let header = reader.headers().unwrap_or_else(|e| fail(e));
    assert_eq!(
        header.iter().collect::<Vec<_>>(),
        ["col1", "col2", "col3", "col4", "col5", "col6"],
        "{}: header",
        path.display()
    );
    reader
        .records()
        .map(|record| {
            let record = record.unwrap_or_else(|e| fail(e));
            let line = record.position().map_or(0, |p| p.line());
            let cells: Vec<f64> = record
                .iter()
                .map(|c| {
                    c.parse().unwrap_or_else(|e| {
                        panic!("{}:{line}: `{c}` is not a number: {e}", path.display())
                    })
                })
                .collect();
            cells.try_into().unwrap_or_else(|c: Vec<f64>| {
                panic!(
                    "{}:{line}: {} columns, expected six",
                    path.display(),
                    c.len()
                )
            })
        })
        .collect()
}

fn dist_mm(a: [f64; 3], b: &[f64]) -> f64 {
    1e3 * ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    0.5 * (v[(n - 1) / 2] + v[n / 2])
}

#[test]
fn group_policy_reproduces_the_groups_processed_files() {
    let robot = robot();
    let data = import_armpi(
        &repo().join("robots/armpi_fpv/recordings/2024-10-03"),
        &robot,
        &RecordingLayout::default(),
        GlitchPolicy::Group,
    )
    .expect("the shipped recordings import");

    let mut table = String::from(
        "file                  realized median / max (mm)   desired median / max (mm)\n",
    );
    let mut failures = Vec::new();
    for (stem, label, run) in FILES {
        let rows = group_file(stem);
        let id = label as u32 * 10 + (run - 1) as u32;
        let tr = data
            .trajectories
            .iter()
            .find(|t| t.id == id)
            .expect("trajectory present");
        assert_eq!((tr.label, rows.len(), tr.steps()), (label, 1000, 1000));
        let realized: Vec<f64> = (0..rows.len())
            .map(|k| dist_mm(tr.xyz[k], &rows[k][3..6]))
            .collect();
        let desired: Vec<f64> = (0..rows.len())
            .map(|k| {
                let p = robot.end_effector(tr.cmd_at(k));
                dist_mm([p.x, p.y, p.z], &rows[k][0..3])
            })
            .collect();
        let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
        let (r_max, d_max) = (max(&realized), max(&desired));
        let (r_med, d_med) = (median(realized), median(desired));
        table.push_str(&format!(
            "{stem:<21} {r_med:>12.3e} / {r_max:<12.3e}   {d_med:>12.3e} / {d_max:<12.3e}\n"
        ));
        if r_max > TOLERANCE_MM || d_max > TOLERANCE_MM {
            failures.push(format!(
                "{stem}: realized median {r_med:.4} mm, max {r_max:.4} mm; desired median \
                 {d_med:.4} mm, max {d_max:.4} mm"
            ));
        }
    }
    eprintln!("group policy vs the group's processed files:\n{table}");
    assert!(
        failures.is_empty(),
        "differences above {TOLERANCE_MM} mm:\n{}",
        failures.join("\n")
    );
}
