//! Successive halving of a selection's grid: every grid point runs first on a share of the
//! calibration runs; the points hopeless there run no further, the others on the next share,
//! round by round, and the survivors of the last round on the rest.

use twinfault_data::Trajectory;
use twinfault_filter::Diagnosis;

use super::Record;
use super::criterion::{best_of, clipped, criteria};

/// Successive halving of a selection's grid: every grid point runs first on a share of the
/// calibration runs, and the points hopeless there run no further; with more rounds, the
/// others run on the next share and are judged again (see the [selection](crate::selection)
/// docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Halving {
    /// Share of each label's calibration runs each round adds, in `(0, 1)`.
    pub share: f64,
    /// Rounds before the last (≥ 1): round `r` judges the points on the first `r · share` of
    /// each label's runs, and `rounds · share < 1`.
    pub rounds: usize,
    /// How many standard errors of the paired difference the best candidate must beat a
    /// point's best candidate by, at every clip, for the point to be dropped.
    pub drop_se: f64,
}

/// The runs of the first round of successive halving and the others, as indices into `runs`:
/// the first `ceil(share · n)` runs of each label (in the runs' order), so the round is
/// stratified like the folds.
pub(super) fn first_round(runs: &[&Trajectory], share: f64) -> (Vec<usize>, Vec<usize>) {
    let mut per_label = std::collections::BTreeMap::<u8, usize>::new();
    for tr in runs {
        *per_label.entry(tr.label).or_insert(0) += 1;
    }
    let mut seen = std::collections::BTreeMap::<u8, usize>::new();
    (0..runs.len()).partition(|&i| {
        let label = runs[i].label;
        let rank = seen.entry(label).or_insert(0);
        let take = (*rank as f64) < (share * per_label[&label] as f64).ceil();
        *rank += 1;
        take
    })
}

/// The runs of round `round` (from 1) of `halving` and the runs it adds to the round before,
/// as indices into `runs` in their order; after the last round (`round > halving.rounds`),
/// every run.
pub(super) fn round_runs(
    runs: &[&Trajectory],
    halving: &Halving,
    round: usize,
) -> (Vec<usize>, Vec<usize>) {
    let upto = |r: usize| -> Vec<usize> {
        match r {
            0 => Vec::new(),
            r if r > halving.rounds => (0..runs.len()).collect(),
            r => first_round(runs, halving.share * r as f64).0,
        }
    };
    let (before, now) = (upto(round - 1), upto(round));
    let added = now
        .iter()
        .copied()
        .filter(|i| !before.contains(i))
        .collect();
    (now, added)
}

/// Diagnoses of the runs at `first` and at `rest` (each in that order), merged into the order
/// of the runs.
pub(super) fn in_run_order(
    first: Vec<Diagnosis>,
    rest: Vec<Diagnosis>,
    first_at: &[usize],
    rest_at: &[usize],
) -> Vec<Diagnosis> {
    let mut all: Vec<(usize, Diagnosis)> = first_at
        .iter()
        .copied()
        .zip(first)
        .chain(rest_at.iter().copied().zip(rest))
        .collect();
    all.sort_by_key(|(i, _)| *i);
    all.into_iter().map(|(_, d)| d).collect()
}

/// Which grid points are hopeless after the first round: at every clip, the best candidate's
/// criterion beats the point's best by more than `drop_se` standard errors of their run-by-run
/// (paired) difference. `point_of` gives each candidate's grid point.
pub(super) fn hopeless_points(
    records: &[Record],
    point_of: &[usize],
    points: usize,
    clips: &[f64],
    drop_se: f64,
) -> Vec<bool> {
    let mut hopeless = vec![true; points];
    for &clip in clips {
        let crit = criteria(records, clip, |_| true);
        let best = best_of(&crit);
        for (p, flag) in hopeless.iter_mut().enumerate() {
            let Some(own) = (0..records.len())
                .filter(|&i| point_of[i] == p)
                .max_by(|&a, &b| crit[a].0.total_cmp(&crit[b].0))
            else {
                *flag = false;
                continue;
            };
            let diff: Vec<f64> = records[best]
                .0
                .iter()
                .zip(&records[own].0)
                .map(|(b, o)| clipped(*b, clip) - clipped(*o, clip))
                .collect();
            let (mean, se) = crate::stats::mean_and_se(&diff);
            // No difference at all is no evidence; a constant one is all the evidence there is.
            let beaten = mean > 0.0 && (se == 0.0 || mean > drop_se * se);
            *flag &= beaten;
        }
    }
    hopeless
}

#[cfg(test)]
mod tests {
    use super::super::tests::{diagnosis, runs_with_labels};
    use super::*;

    #[test]
    fn the_first_round_takes_the_first_share_of_each_label_and_merges_back_in_order() {
        // Labels 0 and 1 with 6 and 3 runs: a third is the first 2 and the first 1.
        let runs = runs_with_labels(&[0, 1, 0, 0, 1, 0, 1, 0, 0]);
        let refs: Vec<&Trajectory> = runs.iter().collect();
        let (first, rest) = first_round(&refs, 1.0 / 3.0);
        assert_eq!(first, vec![0, 1, 2]);
        assert_eq!(rest, vec![3, 4, 5, 6, 7, 8]);
        // The whole share is every run.
        assert_eq!(first_round(&refs, 1.0).1, Vec::<usize>::new());
        // Diagnoses of the two rounds go back to the runs' order.
        let d = |v: f64| diagnosis(vec![v, 1.0, 1.0]);
        let merged = in_run_order(
            first.iter().map(|&i| d(i as f64)).collect(),
            rest.iter().map(|&i| d(i as f64)).collect(),
            &first,
            &rest,
        );
        let order: Vec<f64> = merged.iter().map(|d| d.score[0]).collect();
        assert_eq!(order, (0..9).map(f64::from).collect::<Vec<_>>());
    }

    #[test]
    fn each_round_adds_the_next_share_of_each_label_and_the_last_adds_the_rest() {
        // Labels 0 and 1 with 8 and 4 runs; rounds of a quarter: 2 + 1, then 4 + 2, then all.
        let runs = runs_with_labels(&[0, 1, 0, 0, 1, 0, 1, 0, 0, 1, 0, 0]);
        let refs: Vec<&Trajectory> = runs.iter().collect();
        let h = Halving {
            share: 0.25,
            rounds: 2,
            drop_se: 3.0,
        };
        assert_eq!(round_runs(&refs, &h, 1), (vec![0, 1, 2], vec![0, 1, 2]));
        assert_eq!(
            round_runs(&refs, &h, 2),
            (vec![0, 1, 2, 3, 4, 5], vec![3, 4, 5])
        );
        let (all, added) = round_runs(&refs, &h, 3);
        assert_eq!(all, (0..12).collect::<Vec<_>>());
        assert_eq!(added, (6..12).collect::<Vec<_>>());
        // A round's diagnoses merge with the next round's into the order of the runs, also
        // when they are not yet all of them.
        let d = |v: f64| diagnosis(vec![v, 1.0, 1.0]);
        let merged = in_run_order(vec![d(0.0), d(2.0)], vec![d(1.0), d(5.0)], &[0, 2], &[1, 5]);
        let order: Vec<f64> = merged.iter().map(|d| d.score[0]).collect();
        assert_eq!(order, vec![0.0, 1.0, 2.0, 5.0]);
    }

    #[test]
    fn a_point_is_dropped_only_when_it_trails_the_best_at_every_clip() {
        // Point 0 is right on every run by a factor of 2; point 1 wrong on every run by 2 % (far
        // behind at every clip); point 2 differs from point 0 on one run in 40 (within noise).
        let n = 40;
        let good = (vec![2f64.ln(); n], vec![true; n]);
        let bad = (vec![-(1.02f64.ln()); n], vec![false; n]);
        let mut close = good.clone();
        close.0[7] = -(1.5f64.ln());
        close.1[7] = false;
        let records = vec![good.clone(), bad, close];
        let hopeless = hopeless_points(&records, &[0, 1, 2], 3, &[1.0, 0.01], 3.0);
        assert_eq!(hopeless, vec![false, true, false]);
        // A point behind only at a wide clip (right as often, by less) survives.
        let narrow = (vec![1.01f64.ln(); n], vec![true; n]);
        let records = vec![good, narrow];
        assert_eq!(
            hopeless_points(&records, &[0, 1], 2, &[1.0], 3.0),
            vec![false, true]
        );
        assert_eq!(
            hopeless_points(&records, &[0, 1], 2, &[1.0, 0.001], 3.0),
            vec![false, false]
        );
        // A point's best candidate counts: its other candidates may trail.
        let records = vec![
            (vec![0.5; n], vec![true; n]),
            (vec![-0.5; n], vec![false; n]),
            (vec![0.5; n], vec![true; n]),
        ];
        assert_eq!(
            hopeless_points(&records, &[0, 1, 1], 2, &[1.0], 3.0),
            vec![false, false]
        );
    }
}
