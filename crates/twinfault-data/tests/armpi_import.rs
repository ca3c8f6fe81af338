//! The real ArmPi FPV recordings shipped in `robots/armpi_fpv/recordings/2024-10-03/`, imported
//! with the research group's protocol and checked against an independent re-implementation in
//! this file: its own CSV reading (the csv crate directly), interpolation, command reconstruction
//! and a hand-written forward kinematics from the URDF's joint offsets (none of the importer's or
//! the robot crate's code).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use twinfault_data::{
    Condition, Dataset, GlitchPolicy, RecordingLayout, Source, Trajectory, import_armpi,
};
use twinfault_robot::{ChainSpec, RobotModel};

const STEPS: usize = 1000;
const DT: f64 = 0.01;
const FREEZE: usize = 50;
/// The group's grid step: MATLAB's `linspace` over the 10 s, 1000 points, both ends included.
const GROUP_DT: f64 = 10.0 / 999.0;
/// The group's freeze: MATLAB index 50, 0-based step 49.
const GROUP_FREEZE: usize = 49;

/// How the reference processes a run: glitch readings dropped or interpolated through and
/// clamped, the grid step and the freeze step.
#[derive(Clone, Copy)]
struct Protocol {
    drop: bool,
    dt: f64,
    freeze: usize,
}

impl Protocol {
    const DROP: Self = Self {
        drop: true,
        dt: DT,
        freeze: FREEZE,
    };
    const GROUP: Self = Self {
        drop: false,
        dt: GROUP_DT,
        freeze: GROUP_FREEZE,
    };

    fn of(policy: GlitchPolicy) -> Self {
        match policy {
            GlitchPolicy::Drop => Self::DROP,
            GlitchPolicy::Group => Self::GROUP,
        }
    }
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn recordings() -> PathBuf {
    repo().join("robots/armpi_fpv/recordings/2024-10-03")
}

fn robot() -> &'static RobotModel {
    static ROBOT: OnceLock<RobotModel> = OnceLock::new();
    ROBOT.get_or_init(|| {
        let spec = ChainSpec {
            actuated: (1..=5).map(|j| format!("joint{j}")).collect(),
            end_effector: "gripper_base".into(),
        };
        RobotModel::from_urdf_file(repo().join("robots/armpi_fpv/armpi_fpv.urdf"), &spec)
            .expect("the shipped URDF loads")
    })
}

fn imported(policy: GlitchPolicy) -> &'static Dataset {
    static DROP: OnceLock<Dataset> = OnceLock::new();
    static GROUP: OnceLock<Dataset> = OnceLock::new();
    let cell = match policy {
        GlitchPolicy::Drop => &DROP,
        GlitchPolicy::Group => &GROUP,
    };
    cell.get_or_init(|| {
        import_armpi(&recordings(), robot(), &RecordingLayout::default(), policy)
            .expect("the shipped recordings import")
    })
}

fn trajectory(data: &Dataset, label: u8, run: usize) -> &Trajectory {
    let id = label as u32 * 10 + run as u32;
    data.trajectories
        .iter()
        .find(|t| t.id == id)
        .expect("trajectory present")
}

// ---------------------------------------------------------------------------------------------
// The independent reference.

struct RawCsv {
    header: Vec<String>,
    rows: Vec<Vec<f64>>,
}

impl RawCsv {
    fn read(path: &Path) -> Self {
        let fail = |e: csv::Error| -> ! { panic!("{}: {e}", path.display()) };
        let mut reader = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .flexible(true)
            .from_path(path)
            .unwrap_or_else(|e| fail(e));
        let header = reader
            .headers()
            .unwrap_or_else(|e| fail(e))
            .iter()
            .map(str::to_string)
            .collect();
        let rows = reader
            .records()
            .map(|record| {
                let record = record.unwrap_or_else(|e| fail(e));
                let line = record.position().map_or(0, |p| p.line());
                record
                    .iter()
                    .map(|c| {
                        c.parse().unwrap_or_else(|e| {
                            panic!("{}:{line}: `{c}` is not a number: {e}", path.display())
                        })
                    })
                    .collect()
            })
            .collect();
        Self { header, rows }
    }

    fn col(&self, name: &str) -> usize {
        self.header.iter().position(|h| h == name).unwrap()
    }
}

/// One label folder's raw files, and the motor columns: paper motor `j` is CSV `motor_(7 - j)`.
struct RawLabel {
    cmd: RawCsv,
    dur: RawCsv,
    pos: RawCsv,
    origin: f64,
    cols: [usize; 5],
}

impl RawLabel {
    fn read(label: u8) -> Self {
        let dir = recordings().join(format!("label_{label}"));
        let cmd = RawCsv::read(&dir.join("trajectory_monitoring_cmd.csv"));
        let dur = RawCsv::read(&dir.join("trajectory_monitoring_cmd_duration.csv"));
        let pos = RawCsv::read(&dir.join("trajectory_monitoring_position.csv"));
        let origin = [&cmd, &dur, &pos]
            .iter()
            .map(|f| f.rows[0][0])
            .fold(f64::INFINITY, f64::min);
        let cols = std::array::from_fn(|j| pos.col(&format!("motor_{}", 6 - j)));
        Self {
            cmd,
            dur,
            pos,
            origin,
            cols,
        }
    }

    /// Row index of the run's start sample and its time relative to the origin.
    fn run_start(&self, run: usize) -> (usize, f64) {
        let first_send = self.cmd.rows[7 * run + 1][0];
        let mut start = None;
        for (i, row) in self.pos.rows.iter().enumerate() {
            if row[0] < first_send {
                start = Some(i);
            }
        }
        let start = start.expect("a sample before the first command");
        (start, self.pos.rows[start][0] - self.origin)
    }
}

fn valid(u: f64) -> bool {
    (0.0..=1000.0).contains(&u)
}

/// Linear interpolation by a plain scan for the bracketing samples, ends held.
fn interp_scan(samples: &[(f64, f64)], t: f64) -> f64 {
    if t <= samples[0].0 {
        return samples[0].1;
    }
    for w in samples.windows(2) {
        let ((t0, u0), (t1, u1)) = (w[0], w[1]);
        if t >= t0 && t < t1 {
            return u0 + (u1 - u0) * (t - t0) / (t1 - t0);
        }
    }
    samples[samples.len() - 1].1
}

fn units_to_rad(u: f64) -> f64 {
    (120.0 - u.clamp(0.0, 1000.0) * 240.0 / 1000.0).to_radians()
}

/// Commands and measured positions (rad) per step of one run, by the README's protocol with the
/// given glitch handling, grid step and freeze step.
fn reference_run(label: u8, run: usize, protocol: Protocol) -> (Vec<[f64; 5]>, Vec<[f64; 5]>) {
    let Protocol { drop, dt, freeze } = protocol;
    let raw = RawLabel::read(label);
    let (_, t0) = raw.run_start(run);
    let mut cmd = vec![[0.0; 5]; STEPS];
    let mut pos = vec![[0.0; 5]; STEPS];
    for j in 0..5 {
        let c = raw.cols[j];
        let samples: Vec<(f64, f64)> = raw
            .pos
            .rows
            .iter()
            .map(|r| (r[0] - raw.origin, r[c]))
            .filter(|&(_, u)| !drop || valid(u))
            .collect();
        let position = |t: f64| {
            let u = interp_scan(&samples, t);
            if drop { u } else { u.clamp(0.0, 1000.0) }
        };
        let p0 = position(t0);
        for k in 0..STEPS {
            let t = t0 + k as f64 * dt;
            pos[k][j] = units_to_rad(position(t));
            // Sequential evaluation of the moves: each one linear from the previous target.
            let (mut value, mut previous) = (p0, p0);
            for m in 1..=5 {
                let row = 7 * run + m;
                let send = raw.cmd.rows[row][0] - raw.origin;
                let duration = raw.dur.rows[row][c] / 1000.0;
                let target = raw.cmd.rows[row][c];
                if t < send {
                    break;
                }
                value = if t >= send + duration {
                    target
                } else {
                    previous + (target - previous) * (t - send) / duration
                };
                previous = target;
            }
            cmd[k][j] = units_to_rad(value);
        }
    }
    if (1..=4).contains(&label) {
        let j = label as usize - 1;
        let frozen = pos[freeze][j];
        for p in &mut pos[freeze..] {
            p[j] = frozen;
        }
    }
    (cmd, pos)
}

/// Forward kinematics from the URDF's numbers: joint origins straight up (z) by these offsets,
/// axes z, x, x, x, z, the end-effector (`gripper_base`) at link5's origin.
fn fk(q: &[f64]) -> [f64; 3] {
    const Z: [f64; 5] = [0.028505, 0.0361, 0.10048, 0.094714, 0.05071];
    const AXIS_IS_Z: [bool; 5] = [true, false, false, false, true];
    let mut r = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let mut p = [0.0; 3];
    for i in 0..5 {
        for (pk, rk) in p.iter_mut().zip(&r) {
            *pk += rk[2] * Z[i];
        }
        let (s, c) = q[i].sin_cos();
        let rot = if AXIS_IS_Z[i] {
            [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
        } else {
            [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
        };
        let mut next = [[0.0; 3]; 3];
        for a in 0..3 {
            for b in 0..3 {
                next[a][b] = (0..3).map(|k| r[a][k] * rot[k][b]).sum();
            }
        }
        r = next;
    }
    p
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

// ---------------------------------------------------------------------------------------------

#[test]
fn hand_written_fk_agrees_with_the_urdf_at_home() {
    let home = fk(&[0.0; 5]);
    assert!(dist(home, [0.0, 0.0, 0.310509]) < 1e-12, "{home:?}");
    let p = robot().end_effector(&[0.3, -0.7, 1.1, 0.4, 2.0]);
    assert!(dist(fk(&[0.3, -0.7, 1.1, 0.4, 2.0]), [p.x, p.y, p.z]) < 1e-12);
}

#[test]
fn imported_runs_match_an_independent_implementation_of_the_protocol() {
    // (label, run): healthy with glitches in motors 3..5, stuck motors 1, 2 and 4,
    // steady-state errors of motors 2 and 4.
    let runs = [(0, 2), (1, 4), (2, 5), (4, 5), (6, 4), (8, 3)];
    let mut worst = (0.0f64, 0.0f64, 0.0f64);
    for policy in [GlitchPolicy::Drop, GlitchPolicy::Group] {
        for &(label, run) in &runs {
            let tr = trajectory(imported(policy), label, run);
            let (cmd, pos) = reference_run(label, run, Protocol::of(policy));
            assert_eq!(tr.steps(), STEPS);
            for k in 0..STEPS {
                for j in 0..5 {
                    let e = (tr.pos_at(k)[j] - pos[k][j]).abs();
                    let c = (tr.cmd_at(k)[j] - cmd[k][j]).abs();
                    assert!(
                        e < 1e-9 && c < 1e-9,
                        "label {label} run {run} step {k} joint {j}"
                    );
                    worst.0 = worst.0.max(e).max(c);
                }
                let realized = dist(tr.xyz[k], fk(&pos[k]));
                let d = robot().end_effector(tr.cmd_at(k));
                let desired = dist([d.x, d.y, d.z], fk(&cmd[k]));
                assert!(
                    realized < 1e-6 && desired < 1e-6,
                    "{policy}: label {label} run {run} step {k}: realized {realized:e} m, desired {desired:e} m"
                );
                worst.1 = worst.1.max(realized);
                worst.2 = worst.2.max(desired);
            }
        }
    }
    let (_, drop_pos) = reference_run(0, 2, Protocol::DROP);
    let (_, group_pos) = reference_run(0, 2, Protocol::GROUP);
    let glitch_rad = drop_pos
        .iter()
        .zip(&group_pos)
        .map(|(a, b)| (0..5).map(|j| (a[j] - b[j]).abs()).fold(0.0, f64::max))
        .fold(0.0, f64::max);
    assert!(
        glitch_rad > 0.5,
        "the healthy parity run must exercise a glitch"
    );
    eprintln!(
        "parity, {} runs x 2 policies x {STEPS} steps: max joint error {:e} rad, \
         max realized xyz error {:e} m, max desired xyz error {:e} m",
        runs.len(),
        worst.0,
        worst.1,
        worst.2
    );
}

#[test]
fn every_run_becomes_one_trajectory_of_1000_steps() {
    let data = imported(GlitchPolicy::Drop);
    let m = &data.manifest;
    assert_eq!(data.trajectories.len(), 90);
    assert_eq!((m.trajectories, m.steps, m.dt), (90, STEPS, DT));
    assert_eq!(m.source, Source::Real);
    assert_eq!(m.seed, None);
    assert!(m.faults_post_hoc);
    assert_eq!(m.robot.diagnosed, 4);
    assert_eq!(
        m.robot.joints,
        ["joint1", "joint2", "joint3", "joint4", "joint5"]
    );
    assert_eq!(m.robot.end_effector, "gripper_base");
    assert_eq!(m.robot.urdf_sha256, robot().urdf_sha256);
    assert_eq!(m.labels.len(), 9);
    assert!(m.counts.values().all(|&c| c == 10) && m.counts.len() == 9);
    assert_eq!(m.config["glitches"], "drop");
    let layout: RecordingLayout = serde_json::from_value(m.config["layout"].clone()).unwrap();
    assert_eq!(layout, RecordingLayout::default());
    assert!(
        m.provenance["faults"]
            .as_str()
            .unwrap()
            .contains("post hoc")
    );
    assert_eq!(m.provenance["session"], "2024-10-03");
    let files = m.provenance["files"].as_object().unwrap();
    assert_eq!(files.len(), 27);
    assert!(
        files
            .values()
            .all(|f| f["sha256"].as_str().unwrap().len() == 64)
    );
    assert_eq!(m.provenance["runs"].as_array().unwrap().len(), 90);

    let ids: Vec<u32> = data.trajectories.iter().map(|t| t.id).collect();
    assert_eq!(ids, (0..90).collect::<Vec<u32>>());
    for tr in &data.trajectories {
        tr.check().unwrap();
        assert_eq!((tr.steps(), tr.n_joints, tr.seed), (STEPS, 5, 0));
        assert_eq!(tr.label as u32, tr.id / 10);
        assert!(
            tr.t.iter()
                .enumerate()
                .all(|(k, &t)| t.to_bits() == (k as f64 * DT).to_bits())
        );
        let (motor, onset) = match Condition::from_id(tr.label, 4).unwrap() {
            Condition::Healthy => (None, None),
            Condition::Stuck { motor } => (Some(motor), Some(0.5)),
            Condition::SteadyStateError { motor } => (Some(motor), Some(0.0)),
        };
        assert_eq!(
            (tr.fault_motor, tr.fault_onset_s),
            (motor, onset),
            "{}",
            tr.id
        );
    }

    let dir = tempfile::tempdir().unwrap();
    data.write(&dir.path().join("real")).unwrap();
    let back = Dataset::read(&dir.path().join("real")).unwrap();
    assert!(
        back.manifest == data.manifest,
        "manifest differs after the round trip"
    );
    for (a, b) in back.trajectories.iter().zip(&data.trajectories) {
        assert!(a == b, "trajectory {} differs after the round trip", a.id);
    }
}

#[test]
fn group_policy_samples_the_groups_grid_and_freezes_at_their_index() {
    let data = imported(GlitchPolicy::Group);
    let m = &data.manifest;
    assert_eq!((m.trajectories, m.steps), (90, STEPS));
    assert_eq!(m.dt.to_bits(), GROUP_DT.to_bits());
    assert_eq!(m.config["glitches"], "group");
    let faults = m.provenance["faults"].as_str().unwrap();
    assert!(
        faults.contains("step 49 (the group's MATLAB index 50, t = 0.4905 s)"),
        "{faults}"
    );
    assert!(
        m.provenance["protocol"]
            .as_str()
            .unwrap()
            .contains("MATLAB linspace")
    );
    for tr in &data.trajectories {
        tr.check().unwrap();
        assert!(
            tr.t.iter()
                .enumerate()
                .all(|(k, &t)| t.to_bits() == (k as f64 * GROUP_DT).to_bits())
        );
        assert!((tr.t[STEPS - 1] - 10.0).abs() < 1e-12);
        let onset = match Condition::from_id(tr.label, 4).unwrap() {
            Condition::Healthy => None,
            Condition::Stuck { .. } => Some(GROUP_FREEZE as f64 * GROUP_DT),
            Condition::SteadyStateError { .. } => Some(0.0),
        };
        assert_eq!(tr.fault_onset_s, onset, "{}", tr.id);
    }

    // The group's index is 1-based: 0 has no meaning there, while the default protocol takes it.
    let layout = RecordingLayout {
        freeze_step: 0,
        ..RecordingLayout::default()
    };
    match import_armpi(&recordings(), robot(), &layout, GlitchPolicy::Group) {
        Err(twinfault_data::DataError::Layout { field, .. }) => assert_eq!(field, "freeze_step"),
        other => panic!("{:?}", other.map(|d| d.trajectories.len())),
    }
    assert!(import_armpi(&recordings(), robot(), &layout, GlitchPolicy::Drop).is_ok());
}

#[test]
fn stuck_motor_is_constant_from_the_freeze_step_and_the_others_keep_moving() {
    let units = 240.0f64.to_radians() / 1000.0;
    for policy in [GlitchPolicy::Drop, GlitchPolicy::Group] {
        let freeze = Protocol::of(policy).freeze;
        for tr in &imported(policy).trajectories {
            let stuck = match Condition::from_id(tr.label, 4).unwrap() {
                Condition::Stuck { motor } => Some(motor as usize - 1),
                _ => None,
            };
            for j in 0..4 {
                let col = tr.pos_column(j);
                let tail = &col[freeze..];
                if Some(j) == stuck {
                    assert!(
                        tail.iter().all(|v| v.to_bits() == col[freeze].to_bits()),
                        "{policy}: trajectory {} motor {}",
                        tr.id,
                        j + 1
                    );
                } else {
                    let (lo, hi) = tail
                        .iter()
                        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                            (a.min(v), b.max(v))
                        });
                    assert!(
                        hi - lo > 10.0 * units,
                        "{policy}: trajectory {} motor {} barely moves after step {freeze}",
                        tr.id,
                        j + 1
                    );
                }
            }
        }
    }
}

#[test]
fn drop_removes_glitch_spikes_that_group_reproduces() {
    let limit = 120f64.to_radians();
    let drop = imported(GlitchPolicy::Drop);
    let group = imported(GlitchPolicy::Group);
    let mut checked_steps = 0;
    let mut healthy_runs_at_limit = 0;
    let mut healthy_runs_with_xyz_spike = 0;
    for label in 0..9u8 {
        let raw = RawLabel::read(label);
        for run in 0..10 {
            let (start, t0) = raw.run_start(run);
            let glitch_times: Vec<f64> = raw.pos.rows[start..]
                .iter()
                .map(|r| (r[0] - raw.origin, r))
                .take_while(|(t, _)| *t <= t0 + 10.0)
                .filter(|(_, r)| raw.cols.iter().any(|&c| !valid(r[c])))
                .map(|(t, _)| t)
                .collect();
            let d = trajectory(drop, label, run);
            let g = trajectory(group, label, run);
            for k in 0..STEPS {
                let t = t0 + k as f64 * DT;
                if glitch_times.iter().any(|&tg| (t - tg).abs() <= 0.2) {
                    checked_steps += 1;
                    assert!(
                        d.pos_at(k).iter().all(|q| q.abs() < limit * (1.0 - 1e-3)),
                        "drop: label {label} run {run} step {k}: {:?}",
                        d.pos_at(k)
                    );
                }
            }
            if label == 0 {
                let at_limit = g.pos.iter().any(|q| q.abs() >= limit * (1.0 - 1e-12));
                healthy_runs_at_limit += at_limit as usize;
                let spike = (0..STEPS).any(|k| dist(d.xyz[k], g.xyz[k]) > 0.01);
                healthy_runs_with_xyz_spike += spike as usize;
            }
        }
    }
    eprintln!(
        "glitches: {checked_steps} steps within 0.2 s of a glitch checked under drop; group: \
         {healthy_runs_at_limit}/10 healthy runs reach ±120° in some joint, \
         {healthy_runs_with_xyz_spike}/10 move the end-effector by > 10 mm"
    );
    assert!(checked_steps > 100);
    assert!(healthy_runs_at_limit >= 1);
    assert!(healthy_runs_with_xyz_spike >= 1);
}

/// The group's glitch handling against dropping the glitches on the group's own grid and freeze
/// (the reference, since `GlitchPolicy::Drop` samples a different grid).
#[test]
fn group_and_dropping_differ_only_where_a_glitch_brackets_the_step() {
    let group = imported(GlitchPolicy::Group);
    let dropped = Protocol {
        drop: true,
        ..Protocol::GROUP
    };
    let mut medians_mm = Vec::new();
    let mut means_mm = Vec::new();
    let mut max_mm: f64 = 0.0;
    let mut affected_steps = Vec::new();
    for label in 0..9u8 {
        let raw = RawLabel::read(label);
        let times: Vec<f64> = raw.pos.rows.iter().map(|r| r[0] - raw.origin).collect();
        // Whether motor j's raw readings around time t include a glitch.
        let glitch_around = |j: usize, t: f64| {
            let i = times.iter().rposition(|&s| s <= t).unwrap();
            let c = raw.cols[j];
            let next = (i + 1).min(times.len() - 1);
            !valid(raw.pos.rows[i][c]) || !valid(raw.pos.rows[next][c])
        };
        for run in 0..10 {
            let (_, t0) = raw.run_start(run);
            let (_, d) = reference_run(label, run, dropped);
            let g = trajectory(group, label, run);
            let mut diff: Vec<f64> = (0..STEPS)
                .map(|k| dist(fk(&d[k]), g.xyz[k]) * 1000.0)
                .collect();
            let mut steps = 0;
            for (k, &e) in diff.iter().enumerate() {
                if e > 1e-6 {
                    steps += 1;
                    let explained = (0..4).any(|j| {
                        let frozen = label as usize == j + 1 && k >= GROUP_FREEZE;
                        let step = if frozen { GROUP_FREEZE } else { k };
                        glitch_around(j, t0 + step as f64 * GROUP_DT)
                    });
                    assert!(
                        explained,
                        "label {label} run {run} step {k}: {e} mm without a glitch nearby"
                    );
                }
            }
            if steps > 0 {
                affected_steps.push(steps);
            }
            means_mm.push(diff.iter().sum::<f64>() / STEPS as f64);
            diff.sort_by(f64::total_cmp);
            medians_mm.push(0.5 * (diff[STEPS / 2 - 1] + diff[STEPS / 2]));
            max_mm = max_mm.max(diff[STEPS - 1]);
        }
    }
    let mut sorted = medians_mm.clone();
    sorted.sort_by(f64::total_cmp);
    affected_steps.sort();
    means_mm.sort_by(f64::total_cmp);
    let pick = |q: usize| affected_steps[(affected_steps.len() - 1) * q / 2];
    eprintln!(
        "group vs dropped glitches on the group's grid, per run: median |dxyz| {:.4} mm (largest per-run median {:.4} mm); \
         per-run mean {:.3} mm (median over runs), {:.3} mm (largest); \
         {}/90 runs differ, in {}/{}/{} steps (min/median/max); largest difference {:.1} mm",
        sorted[sorted.len() / 2],
        sorted[sorted.len() - 1],
        means_mm[means_mm.len() / 2],
        means_mm[means_mm.len() - 1],
        affected_steps.len(),
        pick(0),
        pick(1),
        pick(2),
        max_mm
    );
    // Glitches spoil the neighbourhood of a few samples, never most of a run.
    assert!(sorted[sorted.len() - 1] < 1e-6, "{medians_mm:?}");
    assert!(max_mm > 10.0);
}
