//! [`Table`]: one recording CSV file read with the csv crate, keeping the timestamps, the wanted
//! value columns and the line of every row, so that every later error can name file, line and
//! column.

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use crate::error::DataError;

/// One CSV file: timestamps and the wanted value columns, with the line of every row.
#[derive(Debug)]
pub(super) struct Table {
    pub(super) path: PathBuf,
    pub(super) sha256: String,
    /// Names of the value columns, in the order asked for.
    pub(super) columns: Vec<String>,
    /// Unix time (s) per row.
    pub(super) t: Vec<f64>,
    /// 1-based line per row (the header is line 1).
    lines: Vec<u64>,
    /// `values[c][row]`.
    pub(super) values: Vec<Vec<f64>>,
}

impl Table {
    /// Reads `path`, keeping `time_column` and `columns` (found by name in the header).
    pub(super) fn read(
        path: &Path,
        time_column: &str,
        columns: &[String],
    ) -> Result<Self, DataError> {
        let bytes = std::fs::read(path).map_err(|e| DataError::io(path, "cannot read", e))?;
        let sha256 = Sha256::digest(&bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        let csv_error = |e: csv::Error| {
            let line = e.position().map_or(0, |p| p.line());
            let problem = format!("not readable as CSV: {e}");
            match e.into_kind() {
                csv::ErrorKind::Io(io) => DataError::io(path, "cannot read", io),
                _ => DataError::Csv {
                    path: path.to_path_buf(),
                    line,
                    column: "(any)".into(),
                    problem,
                },
            }
        };
        let mut reader = csv::ReaderBuilder::new()
            .flexible(true)
            .trim(csv::Trim::All)
            .from_reader(bytes.as_slice());
        let header: Vec<String> = reader
            .byte_headers()
            .map_err(csv_error)?
            .iter()
            .map(|h| String::from_utf8_lossy(h).into_owned())
            .collect();
        let wanted: Vec<&str> = std::iter::once(time_column)
            .chain(columns.iter().map(String::as_str))
            .collect();
        let mut index = Vec::with_capacity(wanted.len());
        for name in &wanted {
            match header.iter().position(|h| h == name) {
                Some(i) => index.push(i),
                None => {
                    return Err(DataError::Csv {
                        path: path.to_path_buf(),
                        line: 1,
                        column: name.to_string(),
                        problem: format!(
                            "the header has no such column (it has: {})",
                            header.join(", ")
                        ),
                    });
                }
            }
        }

        let mut t = Vec::new();
        let mut lines = Vec::new();
        let mut values = vec![Vec::new(); columns.len()];
        let mut record = csv::ByteRecord::new();
        while reader.read_byte_record(&mut record).map_err(csv_error)? {
            let line = record.position().map_or(0, |p| p.line());
            let mut row = vec![0.0; wanted.len()];
            for (k, (&i, name)) in index.iter().zip(&wanted).enumerate() {
                let cell_error = |problem: String| DataError::Csv {
                    path: path.to_path_buf(),
                    line,
                    column: name.to_string(),
                    problem,
                };
                let Some(cell) = record.get(i) else {
                    return Err(cell_error(format!(
                        "missing cell (the row has {} fields, the header {})",
                        record.len(),
                        header.len()
                    )));
                };
                let text = String::from_utf8_lossy(cell);
                row[k] = text
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| cell_error(format!("`{text}` is not a finite number")))?;
            }
            if let (Some(&prev), Some(&prev_line)) = (t.last(), lines.last())
                && row[0] <= prev
            {
                return Err(DataError::Csv {
                    path: path.to_path_buf(),
                    line,
                    column: time_column.to_string(),
                    problem: format!(
                        "timestamp {} is not after {} on line {prev_line}: timestamps must increase",
                        row[0], prev
                    ),
                });
            }
            t.push(row[0]);
            lines.push(line);
            for (c, v) in values.iter_mut().zip(&row[1..]) {
                c.push(*v);
            }
        }
        Ok(Self {
            path: path.to_path_buf(),
            sha256,
            columns: columns.to_vec(),
            t,
            lines,
            values,
        })
    }

    pub(super) fn error(&self, row: usize, column: &str, problem: String) -> DataError {
        DataError::Csv {
            path: self.path.clone(),
            line: self.line(row),
            column: column.to_string(),
            problem,
        }
    }

    /// The line of `row`; one past the last line for `row == len`.
    pub(super) fn line(&self, row: usize) -> u64 {
        match self.lines.get(row) {
            Some(&l) => l,
            None => self.lines.last().map_or(1, |l| l + 1),
        }
    }
}
