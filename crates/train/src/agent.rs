//! The policy a run trains, whichever class it is: the MLP flow policy ([`PolicyModel`]) or
//! SmolVLA ([`VlaModel`]). The rollout, the PPO update, the scans and the checkpoints hold an
//! [`Agent`] and reach the policy through `policy::ChunkPolicy`; what differs between the
//! classes is what an observation holds ([`ObsRows`]: state, plus camera bytes and instruction
//! token ids for SmolVLA, plus instruction embeddings for the MLP) and how the model file reads.

use envs::{CameraSpec, SuiteSpec, VecEnv};
use policy::optim::{AdamW, Precision};
use policy::{ChainGeometry, ChunkPolicy, Observation, Sample};
use tch::{Kind, Tensor};

use crate::config::{Config, PolicyKind, PpoConfig};
use crate::error::{Result, TrainError};
use crate::model::PolicyModel;
use crate::vla::VlaModel;

/// A policy of either class with its variable store.
pub enum Agent {
    Mlp(Box<PolicyModel>),
    Vla(Box<VlaModel>),
}

/// What conditions a row on its task: the MLP's frozen instruction embeddings `[B, E]`, or
/// SmolVLA's instruction token ids and mask `[B, L]`.
#[derive(Debug)]
pub struct Cond {
    pub instr: Option<Tensor>,
    pub tokens: Option<(Tensor, Tensor)>,
}

impl Cond {
    /// The MLP's conditioning: instruction embeddings.
    pub fn instr(instr: &Tensor) -> Cond {
        Cond {
            instr: Some(instr.shallow_clone()),
            tokens: None,
        }
    }

    fn map(&self, f: impl Fn(&Tensor) -> Tensor) -> Cond {
        Cond {
            instr: self.instr.as_ref().map(&f),
            tokens: self.tokens.as_ref().map(|(t, m)| (f(t), f(m))),
        }
    }

    /// The rows `idx` (e.g. a task table indexed by the slots' tasks).
    pub fn select(&self, idx: &Tensor) -> Cond {
        self.map(|t| t.index_select(0, idx))
    }

    pub fn narrow(&self, start: i64, len: i64) -> Cond {
        self.map(|t| t.narrow(0, start, len))
    }

    /// The rows repeated `n` times in a row block (`[n·B]`, as steps × slots flatten).
    pub fn repeat(&self, n: i64) -> Cond {
        self.map(|t| {
            let mut reps = vec![1i64; t.dim()];
            reps[0] = n;
            t.repeat(reps.as_slice())
        })
    }

    pub fn cat(parts: &[Cond]) -> Cond {
        let all = |f: &dyn Fn(&Cond) -> Option<Tensor>| -> Option<Tensor> {
            let v: Option<Vec<Tensor>> = parts.iter().map(f).collect();
            v.map(|v| Tensor::cat(&v, 0))
        };
        let instr = all(&|c| c.instr.as_ref().map(|t| t.shallow_clone()));
        let ids = all(&|c| c.tokens.as_ref().map(|(t, _)| t.shallow_clone()));
        let masks = all(&|c| c.tokens.as_ref().map(|(_, m)| m.shallow_clone()));
        Cond {
            instr,
            tokens: ids.zip(masks),
        }
    }
}

/// Raw observations of a batch of rows, as the rollout buffer stores them: the state `[B, S]`
/// (f32), the cameras' frames `[B, image_bytes]` (u8, `SuiteSpec::cameras` in order, HWC) when
/// the policy reads them, and the task conditioning.
#[derive(Debug)]
pub struct ObsRows {
    pub state: Tensor,
    pub images: Option<Tensor>,
    pub cond: Cond,
}

impl ObsRows {
    /// The MLP's rows: state and instruction embeddings.
    pub fn state_instr(state: &Tensor, instr: &Tensor) -> ObsRows {
        ObsRows {
            state: state.shallow_clone(),
            images: None,
            cond: Cond::instr(instr),
        }
    }

    pub fn narrow(&self, start: i64, len: i64) -> ObsRows {
        ObsRows {
            state: self.state.narrow(0, start, len),
            images: self.images.as_ref().map(|t| t.narrow(0, start, len)),
            cond: self.cond.narrow(start, len),
        }
    }

    pub fn select(&self, idx: &Tensor) -> ObsRows {
        ObsRows {
            state: self.state.index_select(0, idx),
            images: self.images.as_ref().map(|t| t.index_select(0, idx)),
            cond: self.cond.select(idx),
        }
    }
}

/// The state (and, with `images`, every camera's frame) of `slots`.
pub fn observe(
    env: &dyn VecEnv,
    slots: &[usize],
    images: bool,
) -> Result<(Tensor, Option<Tensor>)> {
    let spec = env.spec();
    let (n, od) = (slots.len(), spec.obs_dim);
    let mut buf = vec![0f32; n * od];
    for (i, &s) in slots.iter().enumerate() {
        env.observe(s, &mut buf[i * od..(i + 1) * od])?;
    }
    let state = Tensor::from_slice(&buf).view([n as i64, od as i64]);
    if !images {
        return Ok((state, None));
    }
    let ib = spec.image_bytes();
    let mut px = vec![0u8; n * ib];
    for (i, &s) in slots.iter().enumerate() {
        env.observe_images(s, &mut px[i * ib..(i + 1) * ib])?;
    }
    Ok((
        state,
        Some(Tensor::from_slice(&px).view([n as i64, ib as i64])),
    ))
}

/// Per camera `[B, 3, H, W]` in [0, 1] from the rows' frame bytes.
pub(crate) fn camera_tensors(images: &Tensor, cameras: &[CameraSpec]) -> Vec<Tensor> {
    let b = images.size()[0];
    let mut start = 0;
    cameras
        .iter()
        .map(|c| {
            let len = c.frame_bytes() as i64;
            let t = images
                .narrow(1, start, len)
                .view([b, c.height as i64, c.width as i64, 3])
                .permute([0, 3, 1, 2])
                .to_kind(Kind::Float)
                / 255.0;
            start += len;
            t
        })
        .collect()
}

/// What the rollout, the update and the scans need of a policy: its `ChunkPolicy`, whether
/// it reads camera frames, and the chunk's actions in the env's units. Implemented by both
/// classes and by [`Agent`].
pub trait Acting {
    fn chunk(&self) -> &dyn ChunkPolicy;

    fn geometry(&self) -> ChainGeometry {
        self.chunk().geometry()
    }

    /// Whether observations must carry the cameras' frames.
    fn needs_images(&self) -> bool;

    /// The actions to execute, `[B, C, D]` flattened: the chain's last state in the env's
    /// units.
    fn actions(&self, sample: &Sample) -> Result<Vec<f32>>;
}

fn flat(a: &Tensor) -> Result<Vec<f32>> {
    Vec::<f32>::try_from(a.to_kind(Kind::Float).contiguous().view([-1])).map_err(|e| {
        TrainError::Run {
            op: "actions",
            reason: e.to_string(),
        }
    })
}

impl Acting for PolicyModel {
    fn chunk(&self) -> &dyn ChunkPolicy {
        &self.policy
    }
    fn needs_images(&self) -> bool {
        false
    }
    fn actions(&self, sample: &Sample) -> Result<Vec<f32>> {
        flat(&sample.action())
    }
}

impl Acting for VlaModel {
    fn chunk(&self) -> &dyn ChunkPolicy {
        &self.policy
    }
    fn needs_images(&self) -> bool {
        true
    }
    /// LeRobot-loaded SmolVLA samples normalised actions: the inverse normalisation first.
    fn actions(&self, sample: &Sample) -> Result<Vec<f32>> {
        flat(&self.unnormalize_actions(&sample.action())?)
    }
}

impl Acting for Agent {
    fn chunk(&self) -> &dyn ChunkPolicy {
        match self {
            Agent::Mlp(m) => m.chunk(),
            Agent::Vla(m) => m.chunk(),
        }
    }
    fn needs_images(&self) -> bool {
        matches!(self, Agent::Vla(_))
    }
    fn actions(&self, sample: &Sample) -> Result<Vec<f32>> {
        match self {
            Agent::Mlp(m) => m.actions(sample),
            Agent::Vla(m) => m.actions(sample),
        }
    }
}

/// The policy's observation of `rows` (frames split per camera of `cameras`).
pub fn observation(rows: &ObsRows, cameras: &[CameraSpec]) -> Observation {
    Observation {
        state: rows.state.shallow_clone(),
        instr: rows.cond.instr.as_ref().map(|t| t.shallow_clone()),
        images: rows
            .images
            .as_ref()
            .map(|t| camera_tensors(t, cameras))
            .unwrap_or_default(),
        image_masks: Vec::new(),
        tokens: rows
            .cond
            .tokens
            .as_ref()
            .map(|(t, m)| (t.shallow_clone(), m.shallow_clone())),
    }
}

impl Agent {
    /// A freshly initialised policy of the configuration's class for `spec` (initial values
    /// from `seed`; SmolVLA from `policy.checkpoint` when one is given).
    pub fn new(cfg: &Config, spec: &SuiteSpec, precision: Precision, seed: u64) -> Result<Agent> {
        Ok(match cfg.policy.kind {
            PolicyKind::Mlp => {
                let pc = crate::pretrain::resolved_policy(cfg, spec)?;
                Agent::Mlp(Box::new(PolicyModel::new(&pc, precision, seed)?))
            }
            PolicyKind::Smolvla => {
                Agent::Vla(Box::new(VlaModel::build(cfg, spec, precision, seed)?))
            }
        })
    }

    /// A model file of either class (the metadata `flowgate.policy_kind` says which; none:
    /// the MLP), in `precision` (the file's own when `None`); also the file's tensors the
    /// policy does not own (the arm's).
    pub fn from_bytes(
        bytes: &[u8],
        file: &str,
        precision: Option<Precision>,
    ) -> Result<(Agent, Vec<(String, Tensor)>)> {
        if crate::vla::file::is_vla_file(bytes, file)? {
            let (m, extra) = VlaModel::from_bytes(bytes, file, precision)?;
            return Ok((Agent::Vla(Box::new(m)), extra));
        }
        let (m, extra) = PolicyModel::from_bytes(bytes, file, precision)?;
        Ok((Agent::Mlp(Box::new(m)), extra))
    }

    /// The model file: every policy tensor plus `extra` (the arm's networks).
    pub fn to_bytes(&self, extra: &[(String, Tensor)]) -> Result<Vec<u8>> {
        match self {
            Agent::Mlp(m) => m.to_bytes(extra),
            Agent::Vla(m) => m.to_bytes(extra),
        }
    }

    pub fn kind(&self) -> PolicyKind {
        match self {
            Agent::Mlp(_) => PolicyKind::Mlp,
            Agent::Vla(_) => PolicyKind::Smolvla,
        }
    }

    pub fn precision(&self) -> Precision {
        match self {
            Agent::Mlp(m) => m.precision,
            Agent::Vla(m) => m.precision,
        }
    }

    /// Rows per sampler block (the scans' numeric geometry).
    pub fn block_rows(&self) -> usize {
        match self {
            Agent::Mlp(m) => m.policy.cfg.block_rows,
            Agent::Vla(m) => m.policy.cfg.block_rows,
        }
    }

    /// The run's sampler settings, the only policy keys a run may choose over its checkpoint.
    pub fn set_sampler(&mut self, logprob: policy::LogProbMode, block_rows: usize) {
        match self {
            Agent::Mlp(m) => {
                m.policy.cfg.logprob = logprob;
                m.policy.cfg.block_rows = block_rows;
            }
            Agent::Vla(m) => {
                m.policy.cfg.logprob = logprob;
                m.policy.cfg.block_rows = block_rows;
            }
        }
    }

    /// The run's two optimizers: the actor (MLP: trunk, heads, noise head; SmolVLA: the
    /// `expert`, `lora`, `vlm` and `noise` groups) and the critic (the value head).
    pub fn optimizers(&self, p: &PpoConfig, precision: Precision) -> Result<(AdamW, AdamW)> {
        match self {
            Agent::Mlp(m) => m.optimizers(p, precision),
            Agent::Vla(m) => m.optimizers(p, precision),
        }
    }

    pub fn noise_head_params(&self) -> i64 {
        self.chunk().noise_head().num_params()
    }

    /// Every task's conditioning, in task order.
    pub fn conditioning(&self, spec: &SuiteSpec) -> Result<Cond> {
        let instructions: Vec<String> = spec.tasks.iter().map(|t| t.instruction.clone()).collect();
        Ok(match self {
            Agent::Mlp(m) => Cond {
                instr: Some(m.policy.encode_instructions(&instructions)),
                tokens: None,
            },
            Agent::Vla(m) => Cond {
                instr: None,
                tokens: Some(m.tokens(&instructions)?),
            },
        })
    }

    /// The policy fits the suite: its state and action widths (and SmolVLA's cameras).
    pub fn check_suite(&self, spec: &SuiteSpec, label: &str) -> Result<()> {
        let bad = |reason: String| TrainError::File {
            path: label.into(),
            reason,
        };
        match self {
            Agent::Mlp(m) => {
                let c = &m.policy.cfg;
                if c.obs_dim != spec.obs_dim || c.act_dim != spec.act_dim {
                    return Err(bad(format!(
                        "policy is for obs {} / act {}, suite {} has {} / {}",
                        c.obs_dim, c.act_dim, spec.name, spec.obs_dim, spec.act_dim
                    )));
                }
                Ok(())
            }
            Agent::Vla(m) => m.check_suite(spec).map_err(bad),
        }
    }
}
