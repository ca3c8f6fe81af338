//! The numbers `twinfault inspect` prints.

use std::collections::BTreeMap;
use std::fmt;

use crate::trajectory::Dataset;

/// Per-label statistics of a dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelSummary {
    /// Label name.
    pub name: String,
    /// Number of trajectories.
    pub count: usize,
    /// Smallest and largest fault onset (s) among them, if any has one.
    pub onset_range: Option<(f64, f64)>,
    /// Mean fault onset (s).
    pub onset_mean: Option<f64>,
}

/// A dataset summary: counts, ranges and onset statistics.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// Source, robot and shape.
    pub header: String,
    /// Per label id.
    pub labels: BTreeMap<u8, LabelSummary>,
    /// Range of each command column (rad), by column name.
    pub ranges: Vec<(String, f64, f64)>,
}

impl Summary {
    /// Computes the summary of a dataset.
    pub fn of(data: &Dataset) -> Self {
        let m = &data.manifest;
        let header = format!(
            "source: {}, robot {} ({} joints, {} diagnosed), {} trajectories x {} steps at dt = {} s",
            m.source,
            m.robot.name,
            m.robot.joints.len(),
            m.robot.diagnosed,
            data.trajectories.len(),
            m.steps,
            m.dt
        );
        let mut labels: BTreeMap<u8, LabelSummary> = BTreeMap::new();
        let mut onsets: BTreeMap<u8, Vec<f64>> = BTreeMap::new();
        for tr in &data.trajectories {
            labels
                .entry(tr.label)
                .or_insert_with(|| LabelSummary {
                    name: data.label_name(tr.label),
                    count: 0,
                    onset_range: None,
                    onset_mean: None,
                })
                .count += 1;
            if let Some(o) = tr.fault_onset_s {
                onsets.entry(tr.label).or_default().push(o);
            }
        }
        for (id, v) in onsets {
            let s = labels.get_mut(&id).expect("label seen");
            let lo = v.iter().cloned().fold(f64::INFINITY, f64::min);
            let hi = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            s.onset_range = Some((lo, hi));
            s.onset_mean = Some(v.iter().sum::<f64>() / v.len() as f64);
        }
        let n = m.robot.joints.len();
        let mut ranges = Vec::new();
        let mut push = |name: String, values: &mut dyn Iterator<Item = f64>| {
            let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(v), b.max(v))
            });
            ranges.push((name, lo, hi));
        };
        for j in 0..n {
            push(
                format!("cmd_{} (rad)", j + 1),
                &mut data
                    .trajectories
                    .iter()
                    .flat_map(|t| t.cmd.iter().skip(j).step_by(n).copied()),
            );
            push(
                format!("pos_{} (rad)", j + 1),
                &mut data
                    .trajectories
                    .iter()
                    .flat_map(|t| t.pos.iter().skip(j).step_by(n).copied()),
            );
        }
        for (i, axis) in ["x", "y", "z"].iter().enumerate() {
            push(
                format!("{axis} (m)"),
                &mut data
                    .trajectories
                    .iter()
                    .flat_map(|t| t.xyz.iter().map(move |p| p[i])),
            );
        }
        Self {
            header,
            labels,
            ranges,
        }
    }
}

impl fmt::Display for Summary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{}", self.header)?;
        writeln!(
            f,
            "\n{:>3}  {:<34} {:>6}  {:>22}",
            "id", "label", "count", "onset s (min/mean/max)"
        )?;
        for (id, s) in &self.labels {
            let onset = match (s.onset_range, s.onset_mean) {
                (Some((lo, hi)), Some(mean)) => format!("{lo:.2} / {mean:.2} / {hi:.2}"),
                _ => "-".to_string(),
            };
            writeln!(f, "{id:>3}  {:<34} {:>6}  {onset:>22}", s.name, s.count)?;
        }
        writeln!(f, "\n{:<16} {:>12} {:>12}", "column", "min", "max")?;
        for (name, lo, hi) in &self.ranges {
            writeln!(f, "{name:<16} {lo:>12.5} {hi:>12.5}")?;
        }
        Ok(())
    }
}
