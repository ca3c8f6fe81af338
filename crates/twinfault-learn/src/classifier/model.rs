//! The classifier network in burn and the trained [`Classifier`] with save/load.

use std::path::Path;

use burn::module::Module;
use burn::nn::Linear;
use burn::tensor::{Device, Tensor, TensorData};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};

use crate::backend::inference_device;
use crate::classifier::config::{ClassifierConfig, Pooling};
use crate::classifier::data::{Standardization, feature_dim};
use crate::error::LearnError;
use crate::lstm::{LstmCell, linear};
use crate::saved;
use crate::surrogate::model::{read_json, write_json};

/// Stacked LSTM layers and a linear head on the pooled last-layer hidden states.
#[derive(Module, Debug)]
pub struct ClassifierNet {
    /// LSTM layers, input first.
    pub cells: Vec<LstmCell>,
    /// `H -> classes` logits.
    pub head: Linear,
}

/// Dropout masks drawn from the config's seeded RNG (burn's own dropout draws from the backend's
/// global RNG, which tests running in parallel would share).
pub(crate) struct Masks<'a> {
    pub rng: &'a mut Xoshiro256PlusPlus,
    pub prob: f64,
}

impl Masks<'_> {
    fn apply(&mut self, x: Tensor<2>) -> Tensor<2> {
        let [b, h] = x.dims();
        let mut mask = vec![0.0f32; b * h];
        draw_mask(self.rng, self.prob, &mut mask);
        let device = x.device();
        x * Tensor::from_data(TensorData::new(mask, [b, h]), &device)
    }
}

/// Fills `mask` with dropout multipliers drawn from `rng` in order: `1 / (1 - prob)` with
/// probability `1 - prob`, else 0.
pub(crate) fn draw_mask(rng: &mut Xoshiro256PlusPlus, prob: f64, mask: &mut [f32]) {
    let keep = 1.0 - prob;
    for v in mask {
        *v = if rng.random::<f64>() < keep {
            (1.0 / keep) as f32
        } else {
            0.0
        };
    }
}

impl ClassifierNet {
    /// A network with weights drawn from `rng`.
    pub fn new(
        rng: &mut Xoshiro256PlusPlus,
        features: usize,
        hidden: usize,
        layers: usize,
        classes: usize,
        device: &Device,
    ) -> Self {
        let cells = (0..layers)
            .map(|l| LstmCell::new(rng, if l == 0 { features } else { hidden }, hidden, device))
            .collect();
        let head = linear(
            rng,
            hidden,
            classes,
            true,
            1.0 / (hidden as f64).sqrt(),
            device,
        );
        Self { cells, head }
    }

    /// Logits `[batch, classes]` of `x: [batch, steps, F]`; dropout only when `masks` is given.
    pub(crate) fn forward(
        &self,
        x: Tensor<3>,
        pooling: Pooling,
        mut masks: Option<Masks<'_>>,
    ) -> Tensor<2> {
        let [b, steps, f] = x.dims();
        let device = x.device();
        let mut states: Vec<_> = self
            .cells
            .iter()
            .map(|c| c.zero_state(b, &device))
            .collect();
        let mut pooled: Option<Tensor<2>> = None;
        let mut last = None;
        for k in 0..steps {
            let mut input = x.clone().narrow(1, k, 1).reshape([b, f]);
            for (cell, state) in self.cells.iter().zip(states.iter_mut()) {
                let s = cell.step(input, state.clone());
                input = match masks.as_mut() {
                    Some(m) if m.prob > 0.0 => m.apply(s.h.clone()),
                    _ => s.h.clone(),
                };
                *state = s;
            }
            if pooling == Pooling::Mean {
                pooled = Some(match pooled {
                    None => input.clone(),
                    Some(p) => p + input.clone(),
                });
            }
            last = Some(input);
        }
        let features = match pooling {
            Pooling::Last => last.expect("at least one step"),
            Pooling::Mean => pooled.expect("at least one step").div_scalar(steps as f64),
        };
        self.head.forward(features)
    }
}

/// File name of the burn record inside a saved classifier directory.
pub const MODEL_FILE: &str = "model.bpk";
/// The standardization statistics.
pub const STANDARDIZATION_FILE: &str = "standardization.json";
/// The resolved [`ClassifierConfig`].
pub const CONFIG_FILE: &str = "config.json";
/// Class count and backend.
pub const META_FILE: &str = "meta.json";

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Meta {
    classes: usize,
    backend: String,
}

/// A trained classifier: the network on the inference device, its standardization and config.
#[derive(Debug, Clone)]
pub struct Classifier {
    pub(crate) net: ClassifierNet,
    pub(crate) stats: Standardization,
    pub(crate) config: ClassifierConfig,
    pub(crate) classes: usize,
}

impl Classifier {
    /// The config it was trained with.
    pub fn config(&self) -> &ClassifierConfig {
        &self.config
    }

    /// Number of classes (the largest training label + 1).
    pub fn classes(&self) -> usize {
        self.classes
    }

    /// Its standardization statistics.
    pub fn standardization(&self) -> &Standardization {
        &self.stats
    }

    /// Writes `model.bpk`, `standardization.json`, `config.json` and `meta.json` into `dir`.
    pub fn save(&self, dir: &Path) -> Result<(), LearnError> {
        std::fs::create_dir_all(dir).map_err(|e| LearnError::io("cannot create", dir, e))?;
        write_json(&dir.join(STANDARDIZATION_FILE), &self.stats)?;
        write_json(&dir.join(CONFIG_FILE), &self.config)?;
        write_json(
            &dir.join(META_FILE),
            &Meta {
                classes: self.classes,
                backend: crate::backend::BACKEND.into(),
            },
        )?;
        let path = dir.join(MODEL_FILE);
        self.net
            .clone()
            .into_record()
            .save(&path)
            .map_err(|e| LearnError::Record {
                path: path.clone(),
                message: e.to_string(),
            })
    }

    /// Reads a directory written by [`save`](Self::save).
    pub fn load(dir: &Path) -> Result<Self, LearnError> {
        let stats_path = dir.join(STANDARDIZATION_FILE);
        let stats: Standardization = read_json(&stats_path)?;
        saved::check_diagnosed(&stats_path, stats.diagnosed)?;
        let dim = feature_dim(stats.diagnosed);
        saved::check_moments(&stats_path, "features", &stats.mean, &stats.sd, dim)?;
        let config_path = dir.join(CONFIG_FILE);
        let config: ClassifierConfig = read_json(&config_path)?;
        config
            .check()
            .map_err(|e| saved::invalid(&config_path, e.to_string()))?;
        let meta_path = dir.join(META_FILE);
        let meta: Meta = read_json(&meta_path)?;
        if !(1..=saved::MAX_CLASSES).contains(&meta.classes) {
            return Err(saved::invalid(
                &meta_path,
                format!(
                    "`classes` = {}, expected 1..={}",
                    meta.classes,
                    saved::MAX_CLASSES
                ),
            ));
        }
        let path = dir.join(MODEL_FILE);
        let record = burn::store::ModuleRecord::load(&path).map_err(|e| LearnError::Record {
            path: path.clone(),
            message: e.to_string(),
        })?;
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
        let skeleton = ClassifierNet::new(
            &mut rng,
            feature_dim(stats.diagnosed),
            config.hidden_size,
            config.layers,
            meta.classes,
            &inference_device(),
        );
        let net = skeleton
            .try_load_record(record)
            .map_err(|e| LearnError::Record {
                path: path.clone(),
                message: e.to_string(),
            })?;
        saved::check_weights(&path, &net)?;
        Ok(Self {
            net,
            stats,
            config,
            classes: meta.classes,
        })
    }
}
