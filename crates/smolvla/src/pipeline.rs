//! A loaded LeRobot SmolVLA directory end to end: raw observations (images in [0, 1], raw
//! state, instruction text or token ids) → the model's inputs, and the sampled chunk → raw
//! actions. The same steps as LeRobot's `policy_preprocessor` / `policy_postprocessor` and
//! `SmolVLAPolicy.prepare_images` / `prepare_state`.

use std::collections::HashMap;
use std::path::Path;

use tch::{nn::VarStore, Device, Kind, Tensor};

use crate::checkpoint::{load_weights, read_config, Io};
use crate::config::SmolVlaConfig;
use crate::error::{invalid, Result};
use crate::layers::Init;
use crate::model::{PrefixInputs, SmolVla};
use crate::normalize::Normalizer;
use crate::preprocess::{pad_vector, prepare_images};
use crate::tokenize::LangTokenizer;

/// Raw observations for a batch.
#[derive(Debug, Default)]
pub struct RawObs {
    /// Camera feature name (`observation.images.top`) → `[B, 3, H, W]` in [0, 1] and an
    /// optional `[B]` padding mask (LeRobot's `<name>_padding_mask`).
    pub images: HashMap<String, (Tensor, Option<Tensor>)>,
    /// `[B, state_dim]`, not normalised.
    pub state: Option<Tensor>,
    /// Instructions, tokenized here; or token ids and mask given directly.
    pub tasks: Option<Vec<String>>,
    pub tokens: Option<(Tensor, Tensor)>,
}

/// Everything a LeRobot directory holds besides the weights.
pub struct Processors {
    pub cfg: SmolVlaConfig,
    pub io: Io,
    pub normalizer: Normalizer,
    pub unnormalizer: Normalizer,
    /// Present when the directory has a tokenizer.json.
    pub tokenizer: Option<LangTokenizer>,
}

impl Processors {
    pub fn from_dir(dir: &Path) -> Result<Processors> {
        let (cfg, io) = read_config(dir)?;
        let normalizer =
            Normalizer::from_pipeline(dir, "policy_preprocessor.json", "normalizer_processor")?;
        let unnormalizer =
            Normalizer::from_pipeline(dir, "policy_postprocessor.json", "unnormalizer_processor")?;
        let tokenizer = if dir.join("tokenizer.json").exists() {
            Some(LangTokenizer::from_dir(dir)?)
        } else {
            None
        };
        Ok(Processors {
            cfg,
            io,
            normalizer,
            unnormalizer,
            tokenizer,
        })
    }

    /// Raw observations → the model's inputs.
    pub fn prepare(&self, raw: &RawObs) -> Result<PrefixInputs> {
        let present: Vec<_> = self
            .io
            .cameras
            .iter()
            .map(|c| {
                raw.images
                    .get(c)
                    .map(|(i, m)| (i.shallow_clone(), m.as_ref().map(|m| m.shallow_clone())))
            })
            .collect();
        let (images, image_masks) = prepare_images(&self.cfg, &present)?;
        let state = raw
            .state
            .as_ref()
            .ok_or_else(|| invalid("prepare", "no observation.state"))?;
        let sd = self.io.state_dim as i64;
        if state.size().last() != Some(&sd) {
            return Err(invalid(
                "prepare",
                format!(
                    "observation.state has shape {:?}, the policy's state width is {sd}",
                    state.size()
                ),
            ));
        }
        let state = self.normalizer.apply("observation.state", state, false)?;
        let state = pad_vector(&state, self.cfg.max_state_dim);
        let (lang_tokens, lang_masks) = match (&raw.tokens, &raw.tasks) {
            (Some((t, m)), _) => (t.to_kind(Kind::Int64), m.to_kind(Kind::Bool)),
            (None, Some(tasks)) => {
                let tok = self.tokenizer.as_ref().ok_or_else(|| {
                    invalid(
                        "prepare",
                        "instructions given but the directory has no tokenizer.json",
                    )
                })?;
                tok.encode(
                    tasks,
                    self.cfg.tokenizer_max_length,
                    self.cfg.pad_language_to == "max_length",
                )?
            }
            (None, None) => {
                return Err(invalid(
                    "prepare",
                    "neither instructions nor token ids given",
                ))
            }
        };
        Ok(PrefixInputs {
            images,
            image_masks,
            lang_tokens,
            lang_masks,
            state,
        })
    }

    /// The chunk `[B, C, max_action_dim]` → raw actions `[B, C, action_dim]`.
    pub fn unnormalize_actions(&self, actions: &Tensor) -> Result<Tensor> {
        let a = actions.narrow(2, 0, self.io.action_dim as i64);
        self.unnormalizer.apply("action", &a, true)
    }
}

/// A LeRobot directory loaded: the model on `device` in `kind`, its store and its processors.
pub struct Loaded {
    pub vs: VarStore,
    pub model: SmolVla,
    pub processors: Processors,
}

impl Loaded {
    pub fn from_dir(dir: &Path, device: Device, kind: Kind) -> Result<Loaded> {
        let processors = Processors::from_dir(dir)?;
        let mut vs = VarStore::new(device);
        vs.set_kind(kind); // no variables yet: sets the kind they are created in
        let model = SmolVla::new(&vs.root(), &processors.cfg, Init::Zeros)?;
        load_weights(&vs, &processors.cfg, &dir.join("model.safetensors"))?;
        Ok(Loaded {
            vs,
            model,
            processors,
        })
    }
}
