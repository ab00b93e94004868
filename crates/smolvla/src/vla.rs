//! SmolVLA as a policy PPO can train (docs/smolvla.md, "As a PPO policy"): Flow-SDE sampling
//! with per-step log-densities over the prefix cache, the replay of stored chains, the
//! behaviour-cloning loss, the value head and arm R's noise head, and the paper's trainable
//! surface. The step arithmetic is `policy::sde` / `policy::chain`, unchanged, so the MLP
//! policy and this one sample and score chains by the same formulas.
//!
//! The prefix (images, language, state) is encoded once per observation and its K/V reused
//! for all K steps: once per block of rows while sampling, once per micro-batch and pass in
//! the update's replay (a fresh cache each time, with gradients wherever parameters train:
//! LoRA on the text layers and the state projection).

use policy::chain::{blocks, pad_rows, step_logprob, step_mask, transitions, ChainOut, Mask};
use policy::heads::{NoiseHead, ValueHead};
use policy::sde::{Grid, StepTable};
use policy::Sigma;
use policy::{Evaluation, Observation, Sample};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::{nn, Device, Kind, Tensor};

use crate::config::SmolVlaConfig;
use crate::error::{expect_shape, invalid, Result, SmolVlaError};
use crate::flow::step_time;
use crate::layers::Init;
use crate::lora;
use crate::model::{PrefixCache, PrefixInputs, SmolVla};
use crate::normalize::Normalizer;
use crate::preprocess::{pad_vector, prepare_images};
pub use crate::vla_config::{group_of, TrainGroup, ValueInput, VlaPolicyConfig};

/// The SmolVLA policy. Variables: the model's under LeRobot's names (`model.…`), the adapters
/// under PEFT's (`….lora_A.weight`), `value.*` and `noise.*` as in the MLP policy.
#[derive(Debug)]
pub struct VlaPolicy {
    pub cfg: VlaPolicyConfig,
    pub model: SmolVla,
    pub value: ValueHead,
    pub noise: NoiseHead,
    /// LeRobot's state normaliser (`observation.state`); none: the state is already normalised.
    pub normalizer: Option<Normalizer>,
    pub lora_params: i64,
    steps: StepTable,
}

enum ChainInput<'a> {
    Draw(&'a Tensor),
    Replay(&'a Tensor),
}

impl VlaPolicy {
    /// Builds the model under `root` (trainability from LeRobot's flags in `model_cfg`), the
    /// adapters, and the heads; initial values from `seed` (`init` for the model: `Zeros` to
    /// load a checkpoint into with `checkpoint::load_weights` afterwards).
    pub fn new(
        root: &nn::Path,
        model_cfg: &SmolVlaConfig,
        cfg: &VlaPolicyConfig,
        init: Init,
        seed: u64,
    ) -> Result<VlaPolicy> {
        cfg.validate(model_cfg)?;
        let mut model = SmolVla::new(root, model_cfg, init)?;
        let lora_params = lora::attach(root, &mut model, cfg.lora_rank, cfg.lora_alpha, seed)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5EED_4EAD);
        let width = match cfg.value_input {
            ValueInput::Features => model_cfg.expert_hidden(),
            ValueInput::Prefix => model_cfg.vlm.text_config.hidden_size,
        };
        let value = ValueHead::new(root / "value", width, &cfg.value_hidden, &mut rng);
        let noise = NoiseHead::new(
            root / "noise",
            model_cfg.num_steps,
            model_cfg.vlm.text_config.hidden_size,
            model_cfg.chunk_size,
            model_cfg.max_action_dim,
            &cfg.noise,
            &mut rng,
        );
        Ok(VlaPolicy {
            cfg: cfg.clone(),
            steps: StepTable::of_grid(Grid::new(model_cfg.num_steps)),
            model,
            value,
            noise,
            normalizer: None,
            lora_params,
        })
    }

    /// A LeRobot `save_pretrained` directory as a policy: the model's weights by LeRobot's
    /// names into `vs` (created in `vs`'s kind), its state normaliser, fresh adapters and heads
    /// from `seed`. `cfg.act_dim` is taken from the directory's action feature.
    pub fn from_dir(
        vs: &nn::VarStore,
        dir: &std::path::Path,
        cfg: &VlaPolicyConfig,
        seed: u64,
    ) -> Result<VlaPolicy> {
        let processors = crate::pipeline::Processors::from_dir(dir)?;
        let cfg = VlaPolicyConfig {
            act_dim: processors.io.action_dim,
            ..cfg.clone()
        };
        let mut p = VlaPolicy::new(&vs.root(), &processors.cfg, &cfg, Init::Zeros, seed)?;
        crate::checkpoint::load_weights(vs, &processors.cfg, &dir.join("model.safetensors"))?;
        p.normalizer = Some(processors.normalizer);
        Ok(p)
    }

    fn k(&self) -> i64 {
        self.model.cfg.num_steps as i64
    }

    fn device(&self) -> Device {
        self.model.embed_tokens.device()
    }

    /// The chain's shape `[b, K+1, C, D]`.
    pub fn chain_shape(&self, b: i64) -> [i64; 4] {
        let m = &self.model.cfg;
        [
            b,
            m.num_steps as i64 + 1,
            m.chunk_size as i64,
            m.max_action_dim as i64,
        ]
    }

    /// The trainable tensors by group (variables of `vs` that require gradients), sorted by
    /// name.
    pub fn trainable(vs: &nn::VarStore) -> Vec<(String, Tensor, TrainGroup)> {
        let mut out: Vec<_> = vs
            .variables()
            .into_iter()
            .filter(|(_, t)| t.requires_grad())
            .map(|(n, t)| {
                let g = group_of(&n);
                (n, t, g)
            })
            .collect();
        out.sort_by(|a, b| a.0.cmp(&b.0));
        out
    }

    /// LeRobot's preprocessing of one observation batch: images resized with padding and
    /// mapped to [-1, 1] (masks per camera), the state normalised and padded to max_state_dim.
    pub fn prepare(&self, obs: &Observation) -> Result<PrefixInputs> {
        let b = obs.rows();
        if b == 0 {
            return Err(invalid("observation", "empty batch"));
        }
        if !obs.image_masks.is_empty() && obs.image_masks.len() != obs.images.len() {
            return Err(invalid(
                "observation",
                format!(
                    "{} images but {} image masks",
                    obs.images.len(),
                    obs.image_masks.len()
                ),
            ));
        }
        let present: Vec<_> = obs
            .images
            .iter()
            .enumerate()
            .map(|(i, img)| {
                Some((
                    img.shallow_clone(),
                    obs.image_masks.get(i).map(|m| m.shallow_clone()),
                ))
            })
            .collect();
        let (images, image_masks) = prepare_images(&self.model.cfg, &present)?;
        let (lang_tokens, lang_masks) = obs.tokens.as_ref().ok_or_else(|| {
            invalid(
                "observation",
                "SmolVLA needs instruction token ids (Observation::tokens)",
            )
        })?;
        let state = match &self.normalizer {
            Some(n) => n.apply("observation.state", &obs.state, false)?,
            None => obs.state.to_kind(Kind::Float),
        };
        if state.size().len() != 2 || state.size()[1] > self.model.cfg.max_state_dim as i64 {
            return Err(invalid(
                "observation",
                format!(
                    "state has shape {:?}, at most max_state_dim = {} columns",
                    state.size(),
                    self.model.cfg.max_state_dim
                ),
            ));
        }
        Ok(PrefixInputs {
            images,
            image_masks,
            lang_tokens: lang_tokens.to_kind(Kind::Int64),
            lang_masks: lang_masks.to_kind(Kind::Bool),
            state: pad_vector(&state, self.model.cfg.max_state_dim),
        })
    }

    fn check(
        &self,
        op: &'static str,
        obs: &Observation,
        chain: &Tensor,
        sigma: &Sigma,
        stoch_step: Option<&Tensor>,
    ) -> Result<Mask> {
        let b = obs.rows();
        expect_shape(op, chain, &self.chain_shape(b))?;
        if let Some(s) = sigma.levels() {
            expect_shape(op, s, &[b])?;
        }
        Ok(step_mask(op, self.cfg.logprob, self.k(), b, stoch_step)?)
    }

    /// The value head's reading of the features or of the pooled prefix.
    fn value_of(&self, features: &Tensor, cache: &PrefixCache) -> Tensor {
        match self.cfg.value_input {
            ValueInput::Features => self.value.forward(features),
            ValueInput::Prefix => self.value.forward(&cache.pooled),
        }
    }

    /// One block of rows: the prefix once, then the K transitions one after the other.
    fn run_block(
        &self,
        inp: &PrefixInputs,
        sigma: &Sigma,
        mask: &Mask,
        input: ChainInput,
    ) -> Result<ChainOut> {
        let k = self.k();
        let cache = self.model.encode_prefix(inp)?;
        let tr = transitions(&self.steps, &self.noise, k, &cache.pooled, sigma, mask);
        let steps = |c: &Tensor| c.tr().contiguous().unsqueeze(-1).unsqueeze(-1);
        let (alpha, beta) = (steps(&tr.alpha), steps(&tr.beta));
        let std = tr.std.transpose(0, 1).contiguous();
        let rows = match &input {
            ChainInput::Draw(t) | ChainInput::Replay(t) => t,
        };
        let b = rows.size()[0];
        let mut x = rows.select(1, 0).to_kind(Kind::Float);
        let (mut states, mut means) = (Vec::new(), Vec::new());
        let mut hidden = None;
        for i in 0..k {
            let t = Tensor::full(
                [b],
                step_time(i as usize, k as usize),
                (Kind::Float, x.device()),
            );
            let out = self.model.velocity(&x, &t, &cache)?;
            // mean = α·x + β·v (the Flow-SDE step, policy::sde::StepTable; Euler under arm R)
            let mean = (out.v * beta.select(0, i)).addcmul(&x, &alpha.select(0, i));
            let next = match &input {
                ChainInput::Draw(noise) => mean.addcmul(&std.select(0, i), &noise.select(1, i + 1)),
                ChainInput::Replay(chain) => chain.select(1, i + 1),
            };
            means.push(mean);
            states.push(x);
            x = next;
            hidden = Some(out.hidden);
        }
        states.push(x);
        let chain = Tensor::stack(&states, 1);
        let mean = Tensor::stack(&means, 1);
        let (h, d) = (self.cfg.exec_steps as i64, self.cfg.act_dim as i64);
        let step_logprob = step_logprob(&chain.narrow(1, 1, k), &mean, &tr.std, mask, h, d);
        let features = pool_chunk(&hidden.expect("K ≥ 2"));
        Ok(ChainOut {
            value: self.value_of(&features, &cache),
            chain,
            step_logprob,
            sigma: tr.sigma,
            features,
        })
    }

    /// Rows in blocks of exactly `block_rows` (the last one padded), each through
    /// [`Self::run_block`].
    fn blocked(
        &self,
        obs: &Observation,
        sigma: &Sigma,
        mask: &Mask,
        chain: &Tensor,
        draw: bool,
    ) -> Result<ChainOut> {
        let r = self.cfg.block_rows as i64;
        let mut outs = Vec::new();
        for (start, len) in blocks(obs.rows(), r) {
            let sl = |t: &Tensor| pad_rows(&t.narrow(0, start, len), r);
            let part = obs.narrow(start, len);
            let padded = Observation {
                state: pad_rows(&part.state, r),
                instr: None,
                images: part.images.iter().map(|t| pad_rows(t, r)).collect(),
                image_masks: part.image_masks.iter().map(|t| pad_rows(t, r)).collect(),
                tokens: part
                    .tokens
                    .as_ref()
                    .map(|(t, m)| (pad_rows(t, r), pad_rows(m, r))),
            };
            let inp = self.prepare(&padded)?;
            let s_rows = sigma.map_rows(sl);
            let rows = sl(chain);
            let input = if draw {
                ChainInput::Draw(&rows)
            } else {
                ChainInput::Replay(&rows)
            };
            let o = self.run_block(&inp, &s_rows, &mask.block(start, len, r), input)?;
            outs.push(o.cut(len, r));
        }
        Ok(ChainOut::cat(outs))
    }

    /// Flow-SDE sampling without gradient: `noise` `[B, K+1, 50, 32]` standard normals
    /// (`noise[:, 0]` starts the chain at t = 1). Rows run in blocks of `block_rows`.
    pub fn sample(
        &self,
        obs: &Observation,
        sigma: &Sigma,
        noise: &Tensor,
        stoch_step: Option<&Tensor>,
    ) -> Result<Sample> {
        let mask = self.check("sample", obs, noise, sigma, stoch_step)?;
        let o = tch::no_grad(|| self.blocked(obs, sigma, &mask, noise, true))?;
        let (chain, e) = o.split();
        Ok(Sample {
            chain,
            logprob: e.logprob,
            step_logprob: e.step_logprob,
            sigma: e.sigma,
            value: e.value,
            features: e.features,
        })
    }

    /// Replays stored chains in the sampler's geometry: bit-identical to what
    /// [`Self::sample`] recorded for them.
    pub fn replay_blocked(
        &self,
        obs: &Observation,
        chain: &Tensor,
        sigma: &Sigma,
        stoch_step: Option<&Tensor>,
    ) -> Result<Evaluation> {
        let mask = self.check("replay_blocked", obs, chain, sigma, stoch_step)?;
        let o = self.blocked(obs, sigma, &mask, chain, false)?;
        Ok(o.split().1)
    }

    /// Replays stored chains under the current weights in the update's geometry: the prefix
    /// once for the whole batch (a fresh cache, with gradients where parameters train), then
    /// all B·K velocity evaluations as one pass over the cache repeated K times (the chain is
    /// stored, so the K steps are independent). Equal to [`Self::replay_blocked`] up to
    /// rounding.
    pub fn evaluate(
        &self,
        obs: &Observation,
        chain: &Tensor,
        sigma: &Sigma,
        stoch_step: Option<&Tensor>,
    ) -> Result<Evaluation> {
        let mask = self.check("evaluate", obs, chain, sigma, stoch_step)?;
        let (b, k) = (obs.rows(), self.k());
        let cache = self.model.encode_prefix(&self.prepare(obs)?)?;
        let tr = transitions(&self.steps, &self.noise, k, &cache.pooled, sigma, &mask);
        let times: Vec<f32> = (0..k as usize)
            .map(|i| step_time(i, k as usize) as f32)
            .collect();
        let t = Tensor::from_slice(&times)
            .to_device(self.device())
            .repeat([b]);
        let x = chain.narrow(1, 0, k).to_kind(Kind::Float);
        let (c, d) = (chain.size()[2], chain.size()[3]);
        let out = self
            .model
            .velocity(&x.reshape([b * k, c, d]), &t, &repeat_rows(&cache, k))?;
        let col = |t: &Tensor| t.unsqueeze(-1).unsqueeze(-1);
        // mean = α·x + β·v for all K steps at once (policy::sde::StepTable; Euler under arm R)
        let mean = out.v.view([b, k, c, d]) * col(&tr.beta) + x * col(&tr.alpha);
        let (h, ad) = (self.cfg.exec_steps as i64, self.cfg.act_dim as i64);
        let step_logprob = step_logprob(&chain.narrow(1, 1, k), &mean, &tr.std, &mask, h, ad);
        let hidden = out.hidden.view([b, k, c, -1]).select(1, k - 1);
        let features = pool_chunk(&hidden);
        let value = self.value_of(&features, &cache);
        Ok(evaluation(step_logprob, tr.sigma, value, features))
    }

    /// Flow-matching loss for behaviour cloning: `x_t = t·ε + (1−t)·a`, target `u = ε − a`,
    /// squared error averaged over the controlled dims (LeRobot drops the padded ones) and over
    /// the real chunk steps (`mask` `[B, C]`, 1 = real step).
    pub fn bc_loss(
        &self,
        obs: &Observation,
        actions: &Tensor,
        mask: &Tensor,
        t: &Tensor,
        eps: &Tensor,
    ) -> Result<Tensor> {
        let b = obs.rows();
        let m = &self.model.cfg;
        let shape = [b, m.chunk_size as i64, m.max_action_dim as i64];
        expect_shape("bc_loss actions", actions, &shape)?;
        expect_shape("bc_loss eps", eps, &shape)?;
        expect_shape("bc_loss mask", mask, &[b, m.chunk_size as i64])?;
        expect_shape("bc_loss t", t, &[b])?;
        let cache = self.model.encode_prefix(&self.prepare(obs)?)?;
        let tb = t.to_kind(Kind::Float).view([-1, 1, 1]);
        let x_t = eps * &tb + actions * (1.0 - &tb);
        let u = eps - actions;
        let v = self
            .model
            .velocity(&x_t, &t.to_kind(Kind::Float), &cache)?
            .v;
        let per_step = (v - u)
            .square()
            .narrow(2, 0, self.cfg.act_dim as i64)
            .mean_dim([2i64].as_slice(), false, Kind::Float);
        let mask = mask.to_kind(Kind::Float);
        Ok((per_step * &mask).sum(Kind::Float) / mask.sum(Kind::Float).clamp_min(1.0))
    }
}

/// `[B, C, F]` → `[B, F]`: the expert's output averaged over the chunk (the controller's and
/// the value head's features).
fn pool_chunk(hidden: &Tensor) -> Tensor {
    hidden
        .mean_dim([1i64].as_slice(), false, Kind::Float)
        .to_kind(Kind::Float)
}

fn sum_steps(step_logprob: &Tensor) -> Tensor {
    step_logprob.sum_dim_intlist([1i64].as_slice(), false, Kind::Float)
}

fn evaluation(step_logprob: Tensor, sigma: Tensor, value: Tensor, features: Tensor) -> Evaluation {
    Evaluation {
        logprob: sum_steps(&step_logprob),
        step_logprob,
        sigma,
        value,
        features,
    }
}

/// The cache with each row repeated `k` times in a row (row b's K steps consecutive, the
/// layout of a stored chain's `[B·K]` rows); gradients flow back to the one cache.
fn repeat_rows(c: &PrefixCache, k: i64) -> PrefixCache {
    let rep = |t: &Tensor| t.repeat_interleave_self_int(k, Some(0), None);
    PrefixCache {
        keys: c.keys.iter().map(rep).collect(),
        values: c.values.iter().map(rep).collect(),
        pad_masks: rep(&c.pad_masks),
        offsets: rep(&c.offsets),
        pooled: rep(&c.pooled),
    }
}

impl From<SmolVlaError> for policy::PolicyError {
    fn from(e: SmolVlaError) -> Self {
        policy::PolicyError::Invalid {
            op: "smolvla",
            reason: e.to_string(),
        }
    }
}

impl policy::ChunkPolicy for VlaPolicy {
    fn geometry(&self) -> policy::ChainGeometry {
        let m = &self.model.cfg;
        policy::ChainGeometry {
            chunk: m.chunk_size,
            pad_dim: m.max_action_dim,
            act_dim: self.cfg.act_dim,
            exec_steps: self.cfg.exec_steps,
            denoise_steps: m.num_steps,
            logprob: self.cfg.logprob,
            feature_dim: m.expert_hidden(),
        }
    }

    fn sample(
        &self,
        obs: &Observation,
        sigma: &Sigma,
        noise: &Tensor,
        stoch_step: Option<&Tensor>,
    ) -> policy::Result<Sample> {
        Ok(VlaPolicy::sample(self, obs, sigma, noise, stoch_step)?)
    }

    fn evaluate(
        &self,
        obs: &Observation,
        chain: &Tensor,
        sigma: &Sigma,
        stoch_step: Option<&Tensor>,
    ) -> policy::Result<Evaluation> {
        Ok(VlaPolicy::evaluate(self, obs, chain, sigma, stoch_step)?)
    }

    fn bc_loss(
        &self,
        obs: &Observation,
        actions: &Tensor,
        mask: &Tensor,
        t: &Tensor,
        eps: &Tensor,
    ) -> policy::Result<Tensor> {
        Ok(VlaPolicy::bc_loss(self, obs, actions, mask, t, eps)?)
    }

    fn value_head(&self) -> &ValueHead {
        &self.value
    }

    fn noise_head(&self) -> &NoiseHead {
        &self.noise
    }
}
