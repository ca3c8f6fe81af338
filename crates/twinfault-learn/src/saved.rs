//! Checks on a saved model's files, so a corrupt or hand-edited folder is refused at load with
//! the file named, instead of allocating a network from a huge size field or stepping to NaN
//! (both found by `tests/fuzz_models.rs`).

use std::path::Path;

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::Tensor;

use crate::error::LearnError;
use crate::lstm::to_vec_f32;

/// The most diagnosed motors a saved model may declare (the ArmPi has 4; labels are `u8`).
pub(crate) const MAX_DIAGNOSED: usize = 64;
/// The most classes a saved classifier may declare (label ids are `u8`).
pub(crate) const MAX_CLASSES: usize = 256;

/// The largest mean magnitude accepted in saved statistics.
const MAX_MEAN: f64 = 1e6;
/// The standard deviations accepted in saved statistics (the fits floor them at 1e-9).
const SD_RANGE: std::ops::RangeInclusive<f64> = 1e-12..=1e6;

/// An error naming `path` and what is wrong in it.
pub(crate) fn invalid(path: &Path, problem: impl Into<String>) -> LearnError {
    LearnError::Saved {
        path: path.to_path_buf(),
        problem: problem.into(),
    }
}

/// `diagnosed` within `1..=MAX_DIAGNOSED`.
pub(crate) fn check_diagnosed(path: &Path, diagnosed: usize) -> Result<(), LearnError> {
    if (1..=MAX_DIAGNOSED).contains(&diagnosed) {
        Ok(())
    } else {
        Err(invalid(
            path,
            format!("`diagnosed` = {diagnosed}, expected 1..={MAX_DIAGNOSED}"),
        ))
    }
}

/// `mean` and `sd` of `what` have `dim` entries each, all finite, every `sd` positive.
pub(crate) fn check_moments(
    path: &Path,
    what: &str,
    mean: &[f64],
    sd: &[f64],
    dim: usize,
) -> Result<(), LearnError> {
    if mean.len() != dim || sd.len() != dim {
        return Err(invalid(
            path,
            format!(
                "`{what}` has {} means and {} standard deviations, expected {dim} of each",
                mean.len(),
                sd.len()
            ),
        ));
    }
    // Finite is not enough: a mean or deviation near f64::MAX overflows to NaN in the first
    // step. Joint angles, positions and their increments live far inside these bounds.
    if let Some((i, v)) = mean
        .iter()
        .enumerate()
        .find(|(_, v)| !(-MAX_MEAN..=MAX_MEAN).contains(*v))
    {
        return Err(invalid(
            path,
            format!("`{what}.mean[{i}]` = {v:?}, expected a finite number within ±{MAX_MEAN:e}"),
        ));
    }
    if let Some((i, v)) = sd.iter().enumerate().find(|(_, v)| !SD_RANGE.contains(*v)) {
        return Err(invalid(
            path,
            format!(
                "`{what}.sd[{i}]` = {v:?}, expected within [{:e}, {:e}]",
                SD_RANGE.start(),
                SD_RANGE.end()
            ),
        ));
    }
    Ok(())
}

/// Every float parameter of `module` is finite; names the first one that is not.
pub(crate) fn check_weights<M: Module>(path: &Path, module: &M) -> Result<(), LearnError> {
    struct Finite {
        at: Vec<String>,
        bad: Option<String>,
    }
    impl ModuleVisitor for Finite {
        fn enter_module(&mut self, name: &str, _container_type: &str) {
            self.at.push(name.to_string());
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.at.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if self.bad.is_none() {
                let values = to_vec_f32(param.val());
                if let Some(v) = values.iter().find(|v| !v.is_finite()) {
                    self.bad = Some(format!("tensor `{}` holds {v:?}", self.at.join(".")));
                }
            }
        }
    }
    let mut visitor = Finite {
        at: Vec::new(),
        bad: None,
    };
    module.visit(&mut visitor);
    match visitor.bad {
        None => Ok(()),
        Some(what) => Err(invalid(
            path,
            format!("{what}; every weight must be finite"),
        )),
    }
}
