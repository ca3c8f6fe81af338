//! Fuzzing the dataset reader (`manifest.json` + `trajectories.parquet`) from a small dataset
//! written by our own writer, three ways:
//!
//! - the manifest's JSON text edited (fields dropped or duplicated, numbers made huge, negative,
//!   NaN or empty, deep nesting);
//! - the Parquet bytes edited, mostly in the footer, where the row counts, offsets and page sizes
//!   live (flipped bits, 1–8-byte size fields overwritten with huge values, truncation);
//! - the table itself rewritten through the parquet crate with a column dropped, renamed,
//!   retyped or made nullable, a cell replaced, or rows split into other row groups.
//!
//! Every case must read, or fail with an error naming the file; never panic, hang or allocate
//! gigabytes (the harness caps the heap); a dataset that reads must pass `Trajectory::check`.
//! Long run: `TWINFAULT_FUZZ_SECONDS=600 cargo test --release -p twinfault-data --test
//! fuzz_dataset -- --nocapture --test-threads=1` (docs/RELIABILITY.md).

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, OnceLock};

use parquet::basic::{Repetition, Type as Physical};
use parquet::data_type::{DoubleType, Int32Type, Int64Type};
use parquet::file::properties::WriterProperties;
use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::Type;
use proptest::prelude::*;
use twinfault_data::{
    Dataset, MANIFEST_FILE, Manifest, RobotInfo, SCHEMA_VERSION, Source, TRAJECTORIES_FILE,
    Trajectory, label_names,
};
use twinfault_fuzz::{
    At, ByteMutation, Format, Mutation, Verdict, apply, apply_bytes, byte_mutations,
    hostile_integer, mutations, run, verdict,
};

const JOINTS: usize = 2;

fn sample(id: u32, steps: usize) -> Trajectory {
    let f = |k: usize, j: usize| ((id as f64 + 1.0) * 0.37 + k as f64 * 0.011 + j as f64).sin();
    let n = JOINTS;
    Trajectory {
        id,
        label: (id % 3) as u8,
        fault_motor: (!id.is_multiple_of(3)).then_some((id % 3) as u8),
        fault_onset_s: (!id.is_multiple_of(3)).then_some(0.05),
        seed: u64::MAX - u64::from(id),
        n_joints: n,
        t: (0..steps).map(|k| k as f64 * 0.01).collect(),
        cmd: (0..steps * n).map(|i| f(i / n, i % n)).collect(),
        pos: (0..steps * n).map(|i| f(i / n, i % n) * 0.9).collect(),
        xyz: (0..steps).map(|k| [f(k, 7), f(k, 8), f(k, 9)]).collect(),
    }
}

/// The seed dataset's two files, written once by `Dataset::write`.
fn seed() -> &'static (Vec<u8>, Vec<u8>) {
    static SEED: OnceLock<(Vec<u8>, Vec<u8>)> = OnceLock::new();
    SEED.get_or_init(|| {
        let mut data = Dataset {
            manifest: Manifest {
                schema_version: SCHEMA_VERSION,
                source: Source::Twin,
                robot: RobotInfo {
                    name: "toy".into(),
                    urdf_sha256: "00".into(),
                    joints: (1..=JOINTS).map(|j| format!("joint{j}")).collect(),
                    diagnosed: 2,
                    end_effector: "tip".into(),
                },
                seed: Some(7),
                dt: 0.01,
                steps: 30,
                labels: label_names(2),
                counts: BTreeMap::new(),
                trajectories: 0,
                faults_post_hoc: false,
                config: serde_json::json!({"dt": 0.01, "steps": 30}),
                provenance: serde_json::Value::Null,
                version: "fuzz".into(),
            },
            trajectories: (0..4).map(|i| sample(i, 30)).collect(),
        };
        data.refresh_counts();
        let dir = tempfile::tempdir().expect("a temp dir");
        let path = dir.path().join("ds");
        data.write(&path).expect("the seed dataset writes");
        let read = |f: &str| std::fs::read(path.join(f)).expect("written just now");
        (read(MANIFEST_FILE), read(TRAJECTORIES_FILE))
    })
}

const JSON: Format = Format {
    nest: ("\"deep\": ", "[", "]"),
    snippets: &[
        "\"steps\": 1000000000000,",
        "\"trajectories\": 18446744073709551615,",
        "\"schema_version\": 2,",
        "\"robot\": {\"name\": \"x\", \"urdf_sha256\": \"\", \"joints\": [], \"diagnosed\": 0, \"end_effector\": \"\"},",
        "\"labels\": {\"300\": \"x\"},",
        "\"unknown_field\": 1,",
        "\"dt\": -1,",
        "{",
        "\"",
    ],
    columns: false,
};

/// One column of a rewritten table.
#[derive(Debug, Clone)]
enum Values {
    I32(Vec<i32>),
    I64(Vec<i64>),
    F64(Vec<f64>),
}

impl Values {
    fn len(&self) -> usize {
        match self {
            Values::I32(v) => v.len(),
            Values::I64(v) => v.len(),
            Values::F64(v) => v.len(),
        }
    }
}

/// The seed table as plain columns, read back with the parquet crate (not our reader).
fn seed_table() -> &'static Vec<(String, Values)> {
    static TABLE: OnceLock<Vec<(String, Values)>> = OnceLock::new();
    TABLE.get_or_init(|| {
        let mut file = tempfile::tempfile().expect("a temp file");
        std::io::Write::write_all(&mut file, &seed().1).expect("written");
        let reader = SerializedFileReader::new(file).expect("the seed parquet reads");
        let schema = reader.metadata().file_metadata().schema_descr_ptr();
        let mut table = Vec::new();
        for i in 0..schema.num_columns() {
            let name = schema.column(i).name().to_string();
            let mut values = match schema.column(i).physical_type() {
                Physical::INT32 => Values::I32(Vec::new()),
                Physical::INT64 => Values::I64(Vec::new()),
                _ => Values::F64(Vec::new()),
            };
            for g in 0..reader.num_row_groups() {
                let group = reader.get_row_group(g).expect("a row group");
                let rows = group.metadata().num_rows() as usize;
                let mut col = group.get_column_reader(i).expect("a column");
                use parquet::column::reader::ColumnReader as C;
                match (&mut col, &mut values) {
                    (C::Int32ColumnReader(r), Values::I32(v)) => {
                        r.read_records(rows, None, None, v).expect("values");
                    }
                    (C::Int64ColumnReader(r), Values::I64(v)) => {
                        r.read_records(rows, None, None, v).expect("values");
                    }
                    (C::DoubleColumnReader(r), Values::F64(v)) => {
                        r.read_records(rows, None, None, v).expect("values");
                    }
                    _ => unreachable!("the seed's own types"),
                }
            }
            table.push((name, values));
        }
        table
    })
}

/// A structural edit of the table before it is written again.
#[derive(Debug, Clone)]
enum TableEdit {
    Drop(At),
    Rename(At, &'static str),
    /// INT32 <-> DOUBLE, INT64 -> INT32.
    Retype(At),
    /// OPTIONAL with every `every`-th value null.
    Nullable(At, u8),
    /// A cell set to a hostile integer or float.
    SetInt(At, At, u64),
    SetFloat(At, At, f64),
    /// Rows per row group.
    Groups(u8),
    /// Rows dropped from the end of every column.
    Shorten(u8),
}

fn table_edits() -> impl Strategy<Value = Vec<TableEdit>> {
    let names = proptest::sample::select(
        &[
            "trajectory",
            "step",
            "t",
            "cmd_1",
            "pos_2",
            "seed",
            "x",
            "other",
        ][..],
    );
    let floats = prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(-1.0),
        Just(1e308),
        Just(0.0),
        any::<f64>(),
    ];
    let one = prop_oneof![
        1 => any::<At>().prop_map(TableEdit::Drop),
        1 => (any::<At>(), names).prop_map(|(c, n)| TableEdit::Rename(c, n)),
        1 => any::<At>().prop_map(TableEdit::Retype),
        1 => (any::<At>(), 1u8..10).prop_map(|(c, e)| TableEdit::Nullable(c, e)),
        3 => (any::<At>(), any::<At>(), hostile_integer())
            .prop_map(|(c, r, v)| TableEdit::SetInt(c, r, v)),
        3 => (any::<At>(), any::<At>(), floats).prop_map(|(c, r, v)| TableEdit::SetFloat(c, r, v)),
        1 => (1u8..=120).prop_map(TableEdit::Groups),
        1 => (1u8..=40).prop_map(TableEdit::Shorten),
    ];
    proptest::collection::vec(one, 1..=3)
}

/// Writes `table` with the given row-group size; nullable columns get definition levels.
fn write_table(
    path: &Path,
    table: &[(String, Values, Option<u8>)],
    group: usize,
) -> parquet::errors::Result<()> {
    let fields = table
        .iter()
        .map(|(name, v, nulls)| {
            let physical = match v {
                Values::I32(_) => Physical::INT32,
                Values::I64(_) => Physical::INT64,
                Values::F64(_) => Physical::DOUBLE,
            };
            let rep = if nulls.is_some() {
                Repetition::OPTIONAL
            } else {
                Repetition::REQUIRED
            };
            Type::primitive_type_builder(name, physical)
                .with_repetition(rep)
                .build()
                .map(Arc::new)
        })
        .collect::<parquet::errors::Result<Vec<_>>>()?;
    let schema = Type::group_type_builder("trajectories")
        .with_fields(fields)
        .build()?;
    let file = std::fs::File::create(path)?;
    let mut writer = SerializedFileWriter::new(
        file,
        Arc::new(schema),
        Arc::new(WriterProperties::builder().build()),
    )?;
    let rows = table.first().map_or(0, |(_, v, _)| v.len());
    let mut start = 0;
    while start < rows || (rows == 0 && start == 0) {
        let end = (start + group).min(rows);
        let mut g = writer.next_row_group()?;
        for (_, values, nulls) in table {
            let mut col = g.next_column()?.expect("one writer per schema column");
            let end = end.min(values.len());
            let start = start.min(end);
            let levels: Option<Vec<i16>> = nulls.map(|every| {
                (start..end)
                    .map(|r| i16::from(!r.is_multiple_of(usize::from(every))))
                    .collect()
            });
            let keep =
                |r: &usize| levels.is_none() || !r.is_multiple_of(usize::from(nulls.unwrap_or(1)));
            let def = levels.as_deref();
            match values {
                Values::I32(v) => {
                    let kept: Vec<i32> = (start..end).filter(keep).map(|r| v[r]).collect();
                    col.typed::<Int32Type>().write_batch(&kept, def, None)?;
                }
                Values::I64(v) => {
                    let kept: Vec<i64> = (start..end).filter(keep).map(|r| v[r]).collect();
                    col.typed::<Int64Type>().write_batch(&kept, def, None)?;
                }
                Values::F64(v) => {
                    let kept: Vec<f64> = (start..end).filter(keep).map(|r| v[r]).collect();
                    col.typed::<DoubleType>().write_batch(&kept, def, None)?;
                }
            }
            col.close()?;
        }
        g.close()?;
        if rows == 0 {
            break;
        }
        start = end;
    }
    writer.close()?;
    Ok(())
}

fn edited_table(edits: &[TableEdit]) -> (Vec<(String, Values, Option<u8>)>, usize) {
    let mut table: Vec<(String, Values, Option<u8>)> = seed_table()
        .iter()
        .map(|(n, v)| (n.clone(), v.clone(), None))
        .collect();
    let mut group = 64 * 30;
    for e in edits {
        let n = table.len();
        if n == 0 {
            break;
        }
        match e {
            TableEdit::Drop(c) => {
                table.remove(c.of(n));
            }
            TableEdit::Rename(c, name) => table[c.of(n)].0 = (*name).to_string(),
            TableEdit::Retype(c) => {
                let v = &mut table[c.of(n)].1;
                *v = match v {
                    Values::I32(x) => Values::F64(x.iter().map(|&a| f64::from(a)).collect()),
                    Values::F64(x) => Values::I32(x.iter().map(|&a| a as i32).collect()),
                    Values::I64(x) => Values::I32(x.iter().map(|&a| a as i32).collect()),
                };
            }
            TableEdit::Nullable(c, every) => table[c.of(n)].2 = Some(*every),
            TableEdit::SetInt(c, r, value) => match &mut table[c.of(n)].1 {
                Values::I32(x) if !x.is_empty() => {
                    let k = r.of(x.len());
                    x[k] = *value as i32;
                }
                Values::I64(x) if !x.is_empty() => {
                    let k = r.of(x.len());
                    x[k] = *value as i64;
                }
                _ => {}
            },
            TableEdit::SetFloat(c, r, value) => {
                if let Values::F64(x) = &mut table[c.of(n)].1
                    && !x.is_empty()
                {
                    let k = r.of(x.len());
                    x[k] = *value;
                }
            }
            TableEdit::Groups(rows) => group = usize::from(*rows),
            TableEdit::Shorten(by) => {
                for (_, v, _) in &mut table {
                    let keep = v.len().saturating_sub(usize::from(*by));
                    match v {
                        Values::I32(x) => x.truncate(keep),
                        Values::I64(x) => x.truncate(keep),
                        Values::F64(x) => x.truncate(keep),
                    }
                }
            }
        }
    }
    (table, group)
}

#[derive(Debug, Clone)]
enum Case {
    Manifest(Vec<Mutation>),
    /// Byte edits of the Parquet file; `footer` aims them at its last 1 KiB.
    Bytes {
        footer: bool,
        edits: Vec<ByteMutation>,
    },
    Table(Vec<TableEdit>),
}

fn case() -> impl Strategy<Value = Case> {
    prop_oneof![
        1 => mutations(JSON, 4).prop_map(Case::Manifest),
        2 => (any::<bool>(), byte_mutations(4))
            .prop_map(|(footer, edits)| Case::Bytes { footer, edits }),
        2 => table_edits().prop_map(Case::Table),
    ]
}

/// The case's dataset folder in a temp dir, and the path its errors must name; `None` if the
/// parquet crate itself refused to write the edited table (columns of unequal length).
struct Prepared {
    _dir: tempfile::TempDir,
    ds: std::path::PathBuf,
    named: std::path::PathBuf,
}

fn prepare(case: &Case) -> Result<Option<Prepared>, TestCaseError> {
    let fail = |e: &dyn std::fmt::Display| TestCaseError::fail(e.to_string());
    let dir = tempfile::tempdir().map_err(|e| fail(&e))?;
    let ds = dir.path().join("ds");
    std::fs::create_dir(&ds).map_err(|e| fail(&e))?;
    let (manifest, parquet) = seed();
    let (mut manifest, mut parquet) = (manifest.clone(), parquet.clone());
    let mut named = ds.join(TRAJECTORIES_FILE);
    match case {
        Case::Manifest(edits) => {
            manifest = apply(&manifest, JSON, edits);
            // A manifest error names the manifest; one it lets through may surface in the table.
            named = ds.clone();
        }
        Case::Bytes { footer, edits } => {
            let focus = if *footer {
                parquet.len().saturating_sub(1024)..parquet.len()
            } else {
                0..parquet.len()
            };
            apply_bytes(&mut parquet, focus, edits);
        }
        Case::Table(edits) => {
            let (table, group) = edited_table(edits);
            let path = ds.join(TRAJECTORIES_FILE);
            if write_table(&path, &table, group.max(1)).is_err() {
                return Ok(None);
            }
            parquet = std::fs::read(&path).map_err(|e| fail(&e))?;
        }
    }
    std::fs::write(ds.join(MANIFEST_FILE), &manifest).map_err(|e| fail(&e))?;
    std::fs::write(ds.join(TRAJECTORIES_FILE), &parquet).map_err(|e| fail(&e))?;
    Ok(Some(Prepared {
        _dir: dir,
        ds,
        named,
    }))
}

fn read(case: &Case) -> Result<Verdict, TestCaseError> {
    let Some(p) = prepare(case)? else {
        // Nothing for our reader to see.
        return Ok(Verdict::Refused);
    };
    let result = Dataset::read(&p.ds);
    if let Ok(data) = &result {
        for tr in &data.trajectories {
            prop_assert!(tr.check().is_ok(), "read back {}: {:?}", tr.id, tr.check());
        }
        prop_assert_eq!(data.trajectories.len(), data.manifest.trajectories);
    }
    verdict(&result, &p.named)
}

#[test]
fn the_seed_reads_and_the_table_rewrite_is_faithful() {
    assert_eq!(
        read(&Case::Manifest(Vec::new())).unwrap(),
        Verdict::Accepted
    );
    // Rewriting the unedited table through the parquet crate (plain encoding, one row group
    // per 7 rows) must still read: the table cases start from a valid file.
    let case = Case::Table(vec![TableEdit::Groups(7)]);
    assert_eq!(read(&case).unwrap(), Verdict::Accepted);
}

#[test]
fn mutated_datasets_read_or_name_the_file() {
    let report = run("dataset", 150, case(), |case| read(&case));
    assert!(report.refused > 0 && report.accepted > 0, "{report:?}");
}

/// The error of reading the seed after `edits` of its Parquet bytes.
fn replay(footer: bool, edits: Vec<ByteMutation>) -> String {
    let case = Case::Bytes { footer, edits };
    let p = prepare(&case).unwrap().unwrap();
    let msg = Dataset::read(&p.ds).unwrap_err().to_string();
    assert!(msg.contains(&p.named.display().to_string()), "{msg}");
    msg
}

/// Regressions: the minimal inputs the fuzzing above found, replayed on the same seed. Each
/// panicked inside the parquet crate before `check_footer` and `check_pages` (see
/// `src/parquet_io.rs`); each must now be refused as corrupt, naming the file.
#[test]
fn a_negative_column_offset_in_the_footer_is_refused() {
    // Panicked: "column start and length should not be negative".
    let msg = replay(
        true,
        vec![ByteMutation::FlipBit(At(15990957027318989667), 0)],
    );
    assert!(msg.contains("corrupt: row group 0, column"), "{msg}");
    assert!(msg.contains("do not lie within the"), "{msg}");
}

#[test]
fn a_page_that_counts_more_values_than_it_holds_is_refused() {
    // Panicked: "index out of bounds: the len is 892 but the index is 892" in the
    // byte-stream-split decoder.
    let msg = replay(
        false,
        vec![ByteMutation::Overwrite(At(7145852746094050793), 0, 1)],
    );
    assert!(msg.contains("corrupt: column `"), "{msg}");
}

#[test]
fn a_dictionary_encoded_page_without_a_dictionary_is_refused() {
    // Panicked: "Decoder for dict should have been set".
    let msg = replay(
        false,
        vec![
            ByteMutation::Delete(At(13549644256312765509), 52),
            ByteMutation::FlipBit(At(14924540077787859334), 1),
        ],
    );
    assert!(msg.contains("corrupt"), "{msg}");
}

#[test]
fn a_footer_claiming_more_rows_than_the_file_can_hold_is_refused() {
    // No panic seen, but every column buffer was sized from this count: refused before that.
    // The seed's 120 rows are a thrift compact i64 field 3 (`num_rows`) after field 2, in the
    // file and row-group metadata: header 0x16, zig-zag varint 0xf0 0x01. Claim 10^12 instead
    // and fix up the footer length.
    let (_, parquet) = seed();
    let meta_len = u32::from_le_bytes(
        parquet[parquet.len() - 8..parquet.len() - 4]
            .try_into()
            .unwrap(),
    );
    let meta_start = parquet.len() - 8 - meta_len as usize;
    let mut footer = parquet[meta_start..parquet.len() - 8].to_vec();
    let mut huge = Vec::new();
    let mut v = 2u64 * 1_000_000_000_000; // zig-zag of 10^12
    while v >= 0x80 {
        huge.push((v as u8) | 0x80);
        v >>= 7;
    }
    huge.push(v as u8);
    let mut hits = 0;
    let mut i = 0;
    while i + 3 <= footer.len() {
        if footer[i..i + 3] == [0x16, 0xf0, 0x01] {
            footer.splice(i + 1..i + 3, huge.iter().copied());
            hits += 1;
        }
        i += 1;
    }
    assert!(
        hits >= 1,
        "the seed's row count was not found in its footer"
    );
    let mut bytes = parquet[..meta_start].to_vec();
    bytes.extend_from_slice(&footer);
    bytes.extend_from_slice(&(footer.len() as u32).to_le_bytes());
    bytes.extend_from_slice(b"PAR1");
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join(MANIFEST_FILE), &seed().0).unwrap();
    std::fs::write(dir.path().join(TRAJECTORIES_FILE), &bytes).unwrap();
    let msg = Dataset::read(dir.path()).unwrap_err().to_string();
    assert!(msg.contains(TRAJECTORIES_FILE), "{msg}");
    assert!(
        msg.contains("claim 1000000000000 rows") && msg.contains("more than a"),
        "{msg}"
    );
}
