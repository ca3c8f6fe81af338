//! Malformed recordings: temporary copies of the shipped `label_0` folder with one defect each.
//! Every error must name the file, the line (1-based, header = line 1) and the column.

use std::path::{Path, PathBuf};

use twinfault_data::{DataError, GlitchPolicy, RecordingLayout, import_armpi};
use twinfault_robot::{ChainSpec, RobotModel};

const CMD: &str = "trajectory_monitoring_cmd.csv";
const DUR: &str = "trajectory_monitoring_cmd_duration.csv";
const POS: &str = "trajectory_monitoring_position.csv";

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn robot() -> RobotModel {
    let spec = ChainSpec {
        actuated: (1..=5).map(|j| format!("joint{j}")).collect(),
        end_effector: "gripper_base".into(),
    };
    RobotModel::from_urdf_file(repo().join("robots/armpi_fpv/armpi_fpv.urdf"), &spec).unwrap()
}

/// A session directory holding a writable copy of the healthy label folder.
struct Corpus {
    dir: tempfile::TempDir,
}

impl Corpus {
    fn new() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let from = repo().join("robots/armpi_fpv/recordings/2024-10-03/label_0");
        let to = dir.path().join("label_0");
        std::fs::create_dir(&to).unwrap();
        for f in [CMD, DUR, POS] {
            std::fs::copy(from.join(f), to.join(f)).unwrap();
        }
        Self { dir }
    }

    fn file(&self, name: &str) -> PathBuf {
        self.dir.path().join("label_0").join(name)
    }

    /// The rows of file `name`, header first, read with the csv crate: row `i` is line `i + 1`.
    fn rows(&self, name: &str) -> Vec<Vec<String>> {
        let path = self.file(name);
        let fail = |e: csv::Error| -> ! { panic!("{}: {e}", path.display()) };
        let mut reader = csv::ReaderBuilder::new()
            .has_headers(false)
            .flexible(true)
            .from_path(&path)
            .unwrap_or_else(|e| fail(e));
        reader
            .records()
            .enumerate()
            .map(|(i, record)| {
                let record = record.unwrap_or_else(|e| fail(e));
                let line = record.position().map_or(0, |p| p.line());
                assert_eq!(line, i as u64 + 1, "{}: a blank line", path.display());
                record.iter().map(str::to_string).collect()
            })
            .collect()
    }

    /// Writes `rows` to file `name` with the csv crate, one line each, ended by `\n`.
    fn write_rows(&self, name: &str, rows: &[Vec<String>]) {
        let path = self.file(name);
        let fail = |e: csv::Error| -> ! { panic!("{}: {e}", path.display()) };
        let mut writer = csv::WriterBuilder::new()
            .flexible(true)
            .from_path(&path)
            .unwrap_or_else(|e| fail(e));
        for row in rows {
            writer.write_record(row).unwrap_or_else(|e| fail(e));
        }
        writer
            .flush()
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    }

    /// Replaces the cell of `column` on 1-based `line`.
    fn set_cell(&self, name: &str, line: usize, column: &str, value: &str) {
        let mut rows = self.rows(name);
        let col = rows[0].iter().position(|h| h == column).unwrap();
        rows[line - 1][col] = value.to_string();
        self.write_rows(name, &rows);
    }

    fn import(&self) -> Result<usize, DataError> {
        import_armpi(
            self.dir.path(),
            &robot(),
            &RecordingLayout::default(),
            GlitchPolicy::Drop,
        )
        .map(|d| d.trajectories.len())
    }

    /// Imports, expects a CSV error at `file:line` in `column`, and checks the message.
    fn expect_csv_error(&self, file: &str, line: u64, column: &str, words: &[&str]) {
        let err = self.import().expect_err("the defect must be reported");
        let msg = err.to_string();
        eprintln!("{msg}");
        match &err {
            DataError::Csv {
                path,
                line: l,
                column: c,
                ..
            } => {
                assert_eq!(path, &self.file(file), "{msg}");
                assert_eq!((*l, c.as_str()), (line, column), "{msg}");
            }
            other => panic!("expected a CSV error, got {other:?}"),
        }
        assert!(msg.contains(&format!("{file}:{line}:")), "{msg}");
        assert!(msg.contains(&format!("column `{column}`")), "{msg}");
        for w in words {
            assert!(msg.contains(w), "`{w}` not in: {msg}");
        }
    }
}

#[test]
fn the_unmodified_copy_imports() {
    assert_eq!(Corpus::new().import().unwrap(), 10);
}

#[test]
fn a_missing_file_is_named() {
    let c = Corpus::new();
    std::fs::remove_file(c.file(DUR)).unwrap();
    let err = c.import().unwrap_err();
    assert!(matches!(err, DataError::Io { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(msg.contains(DUR) && msg.contains("cannot read"), "{msg}");
}

#[test]
fn a_missing_column_names_the_header_line() {
    let c = Corpus::new();
    let mut rows = c.rows(POS);
    for cell in &mut rows[0] {
        *cell = cell.replace("motor_4", "motor_four");
    }
    c.write_rows(POS, &rows);
    c.expect_csv_error(POS, 1, "motor_4", &["no such column", "motor_four"]);
}

#[test]
fn a_non_numeric_cell_is_named() {
    let c = Corpus::new();
    c.set_cell(POS, 57, "motor_3", "12a");
    c.expect_csv_error(POS, 57, "motor_3", &["`12a`", "not a finite number"]);
}

#[test]
fn timestamps_out_of_order_are_named() {
    let c = Corpus::new();
    let rows = c.rows(POS);
    c.set_cell(POS, 200, "timestamp", &rows[200][0]);
    c.set_cell(POS, 201, "timestamp", &rows[199][0]);
    c.expect_csv_error(POS, 201, "timestamp", &["not after", "line 200"]);
}

#[test]
fn a_run_with_too_few_command_rows_is_named() {
    let c = Corpus::new();
    let mut rows = c.rows(CMD);
    rows.truncate(rows.len() - 2);
    c.write_rows(CMD, &rows);
    // 68 rows: runs 1..9 are complete, run 10 starts on line 2 + 63 = 65 with 5 rows.
    c.expect_csv_error(CMD, 65, "timestamp", &["run 10", "only 5 of the 7"]);
}

#[test]
fn a_duration_file_shorter_than_the_commands_is_named() {
    let c = Corpus::new();
    let mut rows = c.rows(DUR);
    rows.truncate(rows.len() - 7);
    c.write_rows(DUR, &rows);
    c.expect_csv_error(DUR, 65, "timestamp", &["63 rows", "has 70"]);
}

#[test]
fn a_duration_timestamp_that_differs_from_the_command_is_named() {
    let c = Corpus::new();
    c.set_cell(DUR, 5, "timestamp", "1677764094.3864256");
    c.expect_csv_error(DUR, 5, "timestamp", &["differs", "line 5"]);
}

#[test]
fn a_motor_without_valid_readings_in_a_run_is_named() {
    let c = Corpus::new();
    let cmd = c.rows(CMD);
    let pos = c.rows(POS);
    let time = |row: &[String]| -> f64 { row[0].parse().unwrap() };
    // Run 3 (0-based 2): first movement command on data row 7 * 2 + 1, i.e. line 17.
    let send = time(&cmd[16]);
    let start = (1..pos.len())
        .rev()
        .find(|&i| time(&pos[i]) < send)
        .unwrap();
    let t0 = time(&pos[start]);
    let mut line = start + 1;
    while line <= pos.len() && time(&pos[line - 1]) <= t0 + 10.0 {
        c.set_cell(POS, line, "motor_2", "-32441.0");
        line += 1;
    }
    c.expect_csv_error(
        POS,
        start as u64 + 1,
        "motor_2",
        &[
            "run 3",
            "no valid reading",
            &format!("lines {}..={}", start + 1, line - 1),
        ],
    );
}

#[test]
fn a_movement_target_outside_the_servo_range_is_named() {
    let c = Corpus::new();
    c.set_cell(CMD, 3, "motor_5", "1200.0");
    c.expect_csv_error(CMD, 3, "motor_5", &["1200", "outside the servo range"]);
}

#[test]
fn a_move_still_running_at_the_next_command_is_named() {
    let c = Corpus::new();
    c.set_cell(DUR, 3, "motor_6", "5000.0");
    c.expect_csv_error(DUR, 3, "motor_6", &["lasts 5 s", "line 4"]);
}

#[test]
fn label_folders_outside_the_scheme_and_empty_sessions_are_reported() {
    let c = Corpus::new();
    std::fs::create_dir(c.dir.path().join("notes")).unwrap();
    assert_eq!(c.import().unwrap(), 10, "other folders are ignored");
    std::fs::rename(c.dir.path().join("label_0"), c.dir.path().join("label_9")).unwrap();
    let msg = c.import().unwrap_err().to_string();
    assert!(
        msg.contains("label_9") && msg.contains("labels 0..=8"),
        "{msg}"
    );
    std::fs::remove_dir_all(c.dir.path().join("label_9")).unwrap();
    let msg = c.import().unwrap_err().to_string();
    assert!(msg.contains("no label folder"), "{msg}");
}

#[test]
fn a_layout_that_does_not_fit_the_robot_is_rejected() {
    let c = Corpus::new();
    let layout = RecordingLayout {
        motor_columns: vec![6, 5, 4, 3],
        ..RecordingLayout::default()
    };
    let err = import_armpi(c.dir.path(), &robot(), &layout, GlitchPolicy::Drop).unwrap_err();
    assert!(
        matches!(
            err,
            DataError::Layout {
                field: "motor_columns",
                ..
            }
        ),
        "{err:?}"
    );
    assert!(err.to_string().contains("5 actuated joints"), "{err}");
}
