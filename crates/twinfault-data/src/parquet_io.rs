//! `trajectories.parquet`: long form, one row per time step, readable by pandas/polars/arrow.
//!
//! Columns: `trajectory` (u32), `label` (u8), `step` (u32), `t`, `cmd_1..cmd_N`, `pos_1..pos_N`,
//! `x`, `y`, `z` (f64), and per trajectory (repeated on each row) `fault_motor` (i8, -1 if none),
//! `fault_onset_s` (f64, NaN if none) and `seed` (u64).

use std::collections::HashMap;
use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use parquet::basic::{Compression, Encoding};
use parquet::column::page::{Page, PageReader};
use parquet::column::reader::ColumnReader;
use parquet::data_type::{DoubleType, Int32Type, Int64Type};
use parquet::file::metadata::ParquetMetaData;
use parquet::file::properties::WriterProperties;
use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::parser::parse_message_type;
use parquet::schema::types::ColumnPath;

use crate::error::DataError;
use crate::trajectory::Trajectory;

/// Trajectories per row group: large enough to compress well, small enough to stream.
const TRAJECTORIES_PER_ROW_GROUP: usize = 64;

/// Records read per call: the decoder sizes its output from a page header's value count, so
/// reading in batches keeps a lying header from allocating more than one batch ahead of the
/// values that actually decode.
const READ_BATCH: usize = 1 << 16;

/// The most rows a file of `bytes` bytes can hold: `t` increases within each trajectory, so no
/// encoding this build decodes (plain, dictionary indices bit-packed at >= 1 bit, byte-stream
/// split under Snappy, which packs at most 64 bytes into 3) stores a row of it in under 1/8 byte.
/// A footer that claims more is corrupt, and is refused before anything is allocated for it.
fn max_rows(bytes: u64) -> u64 {
    bytes.saturating_mul(8)
}

fn column_names(n_joints: usize) -> Vec<String> {
    let mut names: Vec<String> = ["trajectory", "label", "step", "t"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    names.extend((1..=n_joints).map(|j| format!("cmd_{j}")));
    names.extend((1..=n_joints).map(|j| format!("pos_{j}")));
    names.extend(
        ["x", "y", "z", "fault_motor", "fault_onset_s", "seed"]
            .iter()
            .map(|s| s.to_string()),
    );
    names
}

fn schema(n_joints: usize) -> String {
    let mut s = String::from(
        "message trajectories {\n\
         REQUIRED INT32 trajectory (INTEGER(32,false));\n\
         REQUIRED INT32 label (INTEGER(8,false));\n\
         REQUIRED INT32 step (INTEGER(32,false));\n\
         REQUIRED DOUBLE t;\n",
    );
    for prefix in ["cmd", "pos"] {
        for j in 1..=n_joints {
            s.push_str(&format!("REQUIRED DOUBLE {prefix}_{j};\n"));
        }
    }
    s.push_str(
        "REQUIRED DOUBLE x;\nREQUIRED DOUBLE y;\nREQUIRED DOUBLE z;\n\
         REQUIRED INT32 fault_motor (INTEGER(8,true));\n\
         REQUIRED DOUBLE fault_onset_s;\n\
         REQUIRED INT64 seed (INTEGER(64,false));\n}",
    );
    s
}

enum Column {
    I32(Vec<i32>),
    I64(Vec<i64>),
    F64(Vec<f64>),
}

/// Writes trajectories (all with the same joint count) to `path` (not atomically: the caller
/// stages the directory).
pub fn write_trajectories(path: &Path, trajectories: &[Trajectory]) -> Result<(), DataError> {
    let n_joints = trajectories.first().map_or(1, |t| t.n_joints);
    let pq = |source| DataError::Parquet {
        path: path.to_path_buf(),
        source,
    };
    let schema = Arc::new(parse_message_type(&schema(n_joints)).map_err(pq)?);
    let mut props = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .set_dictionary_enabled(false);
    for name in ["trajectory", "label", "step", "fault_motor", "seed"] {
        props = props.set_column_dictionary_enabled(ColumnPath::from(name), true);
    }
    for name in column_names(n_joints) {
        if !["trajectory", "label", "step", "fault_motor", "seed"].contains(&name.as_str()) {
            props = props.set_column_encoding(ColumnPath::from(name), Encoding::BYTE_STREAM_SPLIT);
        }
    }
    let file = File::create(path).map_err(|e| DataError::io(path, "cannot create", e))?;
    let mut writer =
        SerializedFileWriter::new(file, schema, Arc::new(props.build())).map_err(pq)?;
    for chunk in trajectories.chunks(TRAJECTORIES_PER_ROW_GROUP) {
        let columns = to_columns(chunk, n_joints);
        let mut group = writer.next_row_group().map_err(pq)?;
        for column in &columns {
            let mut col = group
                .next_column()
                .map_err(pq)?
                .expect("schema and columns agree");
            match column {
                Column::I32(v) => col.typed::<Int32Type>().write_batch(v, None, None),
                Column::I64(v) => col.typed::<Int64Type>().write_batch(v, None, None),
                Column::F64(v) => col.typed::<DoubleType>().write_batch(v, None, None),
            }
            .map_err(pq)?;
            col.close().map_err(pq)?;
        }
        group.close().map_err(pq)?;
    }
    writer.close().map_err(pq)?;
    Ok(())
}

fn to_columns(chunk: &[Trajectory], n_joints: usize) -> Vec<Column> {
    let rows: usize = chunk.iter().map(|t| t.steps()).sum();
    let per_row_i32 = |f: &dyn Fn(&Trajectory, usize) -> i32| {
        let mut v = Vec::with_capacity(rows);
        for tr in chunk {
            v.extend((0..tr.steps()).map(|k| f(tr, k)));
        }
        Column::I32(v)
    };
    let per_row_f64 = |f: &dyn Fn(&Trajectory, usize) -> f64| {
        let mut v = Vec::with_capacity(rows);
        for tr in chunk {
            v.extend((0..tr.steps()).map(|k| f(tr, k)));
        }
        Column::F64(v)
    };
    let mut cols = vec![
        per_row_i32(&|tr, _| tr.id as i32),
        per_row_i32(&|tr, _| i32::from(tr.label)),
        per_row_i32(&|_, k| k as i32),
        per_row_f64(&|tr, k| tr.t[k]),
    ];
    for j in 0..n_joints {
        cols.push(per_row_f64(&|tr, k| tr.cmd[k * tr.n_joints + j]));
    }
    for j in 0..n_joints {
        cols.push(per_row_f64(&|tr, k| tr.pos[k * tr.n_joints + j]));
    }
    for i in 0..3 {
        cols.push(per_row_f64(&|tr, k| tr.xyz[k][i]));
    }
    cols.push(per_row_i32(&|tr, _| tr.fault_motor.map_or(-1, i32::from)));
    cols.push(per_row_f64(&|tr, _| tr.fault_onset_s.unwrap_or(f64::NAN)));
    let mut seeds = Vec::with_capacity(rows);
    for tr in chunk {
        // UINT_64 is stored as the two's-complement bit pattern of INT64.
        seeds.extend(std::iter::repeat_n(tr.seed as i64, tr.steps()));
    }
    cols.push(Column::I64(seeds));
    cols
}

/// Reads `trajectories.parquet` back; `n_joints` comes from the manifest.
pub fn read_trajectories(path: &Path, n_joints: usize) -> Result<Vec<Trajectory>, DataError> {
    let pq = |source| DataError::Parquet {
        path: path.to_path_buf(),
        source,
    };
    let file = File::open(path).map_err(|e| DataError::io(path, "cannot open", e))?;
    let file_len = file
        .metadata()
        .map_err(|e| DataError::io(path, "cannot stat", e))?
        .len();
    let reader = SerializedFileReader::new(file).map_err(pq)?;
    check_footer(path, reader.metadata(), file_len)?;
    let schema = reader.metadata().file_metadata().schema_descr();
    let index: HashMap<String, usize> = (0..schema.num_columns())
        .map(|i| (schema.column(i).name().to_string(), i))
        .collect();
    let names = column_names(n_joints);
    let mut positions = Vec::with_capacity(names.len());
    for name in &names {
        let &i = index.get(name).ok_or_else(|| DataError::Column {
            path: path.to_path_buf(),
            column: name.clone(),
            problem: format!("missing (the manifest declares {n_joints} joints)"),
        })?;
        positions.push(i);
    }

    // The parquet crate indexes some decoded buffers without checking them against the page
    // headers; what `check_pages` cannot rule out in advance still must not take the caller
    // down, so a panic in the decoder becomes an error naming the file.
    let decoded = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        read_groups(path, &reader, &positions, &names)
    }));
    let columns = decoded.unwrap_or_else(|panic| {
        let what = panic
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| panic.downcast_ref::<&str>().copied())
            .unwrap_or("no message");
        Err(DataError::Corrupt {
            path: path.to_path_buf(),
            problem: format!("the Parquet decoder failed on a corrupt page ({what})"),
        })
    })?;
    if columns.is_empty() {
        return Ok(Vec::new());
    }
    from_columns(path, &names, columns, n_joints)
}

fn read_groups(
    path: &Path,
    reader: &SerializedFileReader<File>,
    positions: &[usize],
    names: &[String],
) -> Result<Vec<Column>, DataError> {
    let pq = |source| DataError::Parquet {
        path: path.to_path_buf(),
        source,
    };
    let mut columns: Vec<Column> = Vec::new();
    for g in 0..reader.num_row_groups() {
        let group = reader.get_row_group(g).map_err(pq)?;
        let rows = group.metadata().num_rows() as usize;
        for (c, (&i, name)) in positions.iter().zip(names).enumerate() {
            check_pages(path, group.get_column_page_reader(i).map_err(pq)?, name)?;
            let col = read_column(group.get_column_reader(i).map_err(pq)?, rows, path, name)?;
            if g == 0 {
                columns.push(col);
            } else {
                match (&mut columns[c], col) {
                    (Column::I32(a), Column::I32(b)) => a.extend(b),
                    (Column::I64(a), Column::I64(b)) => a.extend(b),
                    (Column::F64(a), Column::F64(b)) => a.extend(b),
                    _ => unreachable!("a column keeps its type across row groups"),
                }
            }
        }
    }
    Ok(columns)
}

/// Checks what the parquet crate's decoder assumes and does not check, both found by
/// `tests/fuzz_dataset.rs`: that each byte-stream-split page holds the values its header counts
/// (it indexes past the end of the buffer otherwise), and that a dictionary-encoded page comes
/// after a dictionary page (it panics on an `expect` otherwise).
fn check_pages(path: &Path, pages: Box<dyn PageReader>, name: &str) -> Result<(), DataError> {
    let corrupt = |problem: String| DataError::Corrupt {
        path: path.to_path_buf(),
        problem,
    };
    let mut dictionary = false;
    for (k, page) in pages.enumerate() {
        let page = page.map_err(|source| DataError::Parquet {
            path: path.to_path_buf(),
            source,
        })?;
        let encoding = match &page {
            Page::DictionaryPage { .. } => {
                dictionary = true;
                continue;
            }
            Page::DataPage { encoding, .. } | Page::DataPageV2 { encoding, .. } => *encoding,
        };
        if matches!(
            encoding,
            Encoding::RLE_DICTIONARY | Encoding::PLAIN_DICTIONARY
        ) && !dictionary
        {
            return Err(corrupt(format!(
                "column `{name}`, page {k}: dictionary-encoded, but no dictionary page precedes it"
            )));
        }
        let (values, bytes) = match &page {
            Page::DataPage {
                buf,
                num_values,
                encoding: Encoding::BYTE_STREAM_SPLIT,
                ..
            } => (u64::from(*num_values), buf.len() as u64),
            Page::DataPageV2 {
                buf,
                num_values,
                num_nulls,
                encoding: Encoding::BYTE_STREAM_SPLIT,
                def_levels_byte_len,
                rep_levels_byte_len,
                ..
            } => (
                u64::from(num_values.saturating_sub(*num_nulls)),
                (buf.len() as u64)
                    .saturating_sub(u64::from(*def_levels_byte_len))
                    .saturating_sub(u64::from(*rep_levels_byte_len)),
            ),
            _ => continue,
        };
        if values.saturating_mul(8) > bytes {
            return Err(corrupt(format!(
                "column `{name}`, page {k}: the header counts {values} values but the page \
                 holds {bytes} bytes of them"
            )));
        }
    }
    Ok(())
}

/// Checks the sizes and offsets the footer claims against the file before any is acted on: the
/// parquet crate panics on a negative column offset or size (found by `tests/fuzz_dataset.rs`),
/// and a row count is what the column buffers are sized from.
fn check_footer(path: &Path, meta: &ParquetMetaData, file_len: u64) -> Result<(), DataError> {
    let corrupt = |problem: String| DataError::Corrupt {
        path: path.to_path_buf(),
        problem,
    };
    let mut total: u64 = 0;
    for (g, group) in meta.row_groups().iter().enumerate() {
        let rows = u64::try_from(group.num_rows())
            .map_err(|_| corrupt(format!("row group {g} claims {} rows", group.num_rows())))?;
        total = total.saturating_add(rows);
        if total > max_rows(file_len) {
            return Err(corrupt(format!(
                "the row groups claim {total} rows by row group {g}, more than a {file_len}-byte \
                 file can hold (at most {})",
                max_rows(file_len)
            )));
        }
        for column in group.columns() {
            let start = column
                .dictionary_page_offset()
                .unwrap_or(column.data_page_offset());
            let len = column.compressed_size();
            let inside = u64::try_from(start)
                .ok()
                .zip(u64::try_from(len).ok())
                .and_then(|(s, l)| s.checked_add(l))
                .is_some_and(|end| end <= file_len);
            if !inside {
                return Err(corrupt(format!(
                    "row group {g}, column `{}`: {len} bytes from offset {start} do not lie \
                     within the {file_len}-byte file",
                    column.column_path()
                )));
            }
        }
    }
    Ok(())
}

/// Reads `rows` records in batches of [`READ_BATCH`]; `None` if the column ends early.
fn read_batched<T: parquet::data_type::DataType>(
    r: &mut parquet::column::reader::ColumnReaderImpl<T>,
    rows: usize,
) -> parquet::errors::Result<Option<Vec<T::T>>>
where
    T::T: Default + Clone,
{
    let mut v = Vec::with_capacity(rows.min(READ_BATCH));
    while v.len() < rows {
        let want = (rows - v.len()).min(READ_BATCH);
        let (n, _, _) = r.read_records(want, None, None, &mut v)?;
        if n == 0 {
            return Ok(None);
        }
    }
    Ok(Some(v))
}

fn read_column(
    reader: ColumnReader,
    rows: usize,
    path: &Path,
    name: &str,
) -> Result<Column, DataError> {
    let pq = |source| DataError::Parquet {
        path: path.to_path_buf(),
        source,
    };
    let expect = |want: &str| DataError::Column {
        path: path.to_path_buf(),
        column: name.to_string(),
        problem: format!("expected a required {want} column"),
    };
    let want_f64 = !["trajectory", "label", "step", "fault_motor", "seed"].contains(&name);
    Ok(match reader {
        ColumnReader::Int32ColumnReader(mut r) if name != "seed" && !want_f64 => {
            match read_batched(&mut r, rows).map_err(pq)? {
                Some(v) => Column::I32(v),
                None => return Err(expect("INT32 (no nulls)")),
            }
        }
        ColumnReader::Int64ColumnReader(mut r) if name == "seed" => {
            match read_batched(&mut r, rows).map_err(pq)? {
                Some(v) => Column::I64(v),
                None => return Err(expect("INT64 (no nulls)")),
            }
        }
        ColumnReader::DoubleColumnReader(mut r) if want_f64 => {
            match read_batched(&mut r, rows).map_err(pq)? {
                Some(v) => Column::F64(v),
                None => return Err(expect("DOUBLE (no nulls)")),
            }
        }
        _ => {
            return Err(expect(if want_f64 {
                "DOUBLE"
            } else if name == "seed" {
                "INT64"
            } else {
                "INT32"
            }));
        }
    })
}

fn from_columns(
    path: &Path,
    names: &[String],
    columns: Vec<Column>,
    n_joints: usize,
) -> Result<Vec<Trajectory>, DataError> {
    let by_name: HashMap<&str, &Column> = names
        .iter()
        .map(|n| n.as_str())
        .zip(columns.iter())
        .collect();
    let i32s = |n: &str| match by_name[n] {
        Column::I32(v) => v.as_slice(),
        _ => unreachable!(),
    };
    let f64s = |n: &str| match by_name[n] {
        Column::F64(v) => v.as_slice(),
        _ => unreachable!(),
    };
    let seeds = match by_name["seed"] {
        Column::I64(v) => v.as_slice(),
        _ => unreachable!(),
    };
    let (ids, labels, steps, t) = (i32s("trajectory"), i32s("label"), i32s("step"), f64s("t"));
    let (fault, onset) = (i32s("fault_motor"), f64s("fault_onset_s"));
    let cmd: Vec<&[f64]> = (1..=n_joints).map(|j| f64s(&format!("cmd_{j}"))).collect();
    let pos: Vec<&[f64]> = (1..=n_joints).map(|j| f64s(&format!("pos_{j}"))).collect();
    let xyz = [f64s("x"), f64s("y"), f64s("z")];

    let mut out: Vec<Trajectory> = Vec::new();
    let mut start = 0;
    while start < ids.len() {
        let id = ids[start];
        let mut end = start;
        while end < ids.len() && ids[end] == id {
            end += 1;
        }
        let traj = id as u32;
        let bad = |problem: String| DataError::Inconsistent {
            path: path.to_path_buf(),
            trajectory: traj,
            problem,
        };
        if out.iter().any(|t| t.id == traj) {
            return Err(bad("its rows are not contiguous".into()));
        }
        for (k, r) in (start..end).enumerate() {
            if steps[r] != k as i32 {
                return Err(bad(format!(
                    "row {r}: step {} where {k} was expected",
                    steps[r]
                )));
            }
            if labels[r] != labels[start] || fault[r] != fault[start] || seeds[r] != seeds[start] {
                return Err(bad(format!(
                    "row {r}: label, fault_motor or seed changes within the trajectory"
                )));
            }
        }
        let label = u8::try_from(labels[start])
            .map_err(|_| bad(format!("label {} is not a u8", labels[start])))?;
        let fault_motor = match fault[start] {
            -1 => None,
            m if (1..=i32::from(u8::MAX)).contains(&m) => Some(m as u8),
            m => {
                return Err(bad(format!(
                    "fault_motor {m}: expected -1 or a motor number >= 1"
                )));
            }
        };
        let onset_value = onset[start];
        let n = end - start;
        let mut c = Vec::with_capacity(n * n_joints);
        let mut p = Vec::with_capacity(n * n_joints);
        for r in start..end {
            c.extend(cmd.iter().map(|col| col[r]));
            p.extend(pos.iter().map(|col| col[r]));
        }
        out.push(Trajectory {
            id: traj,
            label,
            fault_motor,
            fault_onset_s: (!onset_value.is_nan()).then_some(onset_value),
            seed: seeds[start] as u64,
            n_joints,
            t: t[start..end].to_vec(),
            cmd: c,
            pos: p,
            xyz: (start..end)
                .map(|r| [xyz[0][r], xyz[1][r], xyz[2][r]])
                .collect(),
        });
        start = end;
    }
    Ok(out)
}
