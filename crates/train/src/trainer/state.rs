//! The training state and its checkpoint: the one place resume reads and writes.
//!
//! A checkpoint is the model file (the policy's weights plus the arm's networks) and the
//! training-state file, whose tensors [`TrainState::to_tensors`] names and
//! [`TrainState::from_tensors`] reads back: both optimizers, the arm's state, the rollout noise
//! stream, and each env slot's current episode (its identity and the actions taken since its
//! reset, replayed on resume), so that a resumed run continues bit for bit.
//! docs/checkpoints.md lists the names.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use envs::Suite;
use explore::Arm;
use policy::optim::AdamW;
use policy::weights;
use rand_chacha::ChaCha8Rng;
use tch::Tensor;

use crate::agent::{Acting, Agent};
use crate::config::Config;
use crate::error::{Result, TrainError};
use crate::rng;
use crate::rollout::{Collector, SlotTrack};
use crate::scan::code_version;

/// Format tag of the training-state file.
const STATE_FORMAT: &str = "flowgate.train_state/1";

/// Everything that changes as a run trains.
pub struct TrainState {
    pub model: Agent,
    pub actor: AdamW,
    pub critic: AdamW,
    pub arm: Box<dyn Arm>,
    pub collector: Collector,
    /// Iterations completed (= the iteration number of the current weights).
    pub iteration: u64,
}

/// A checkpoint read back for resume.
pub struct Saved {
    /// The model file's tensors beyond the policy's (the arm's networks).
    pub model_extra: HashMap<String, Tensor>,
    /// The training-state file's tensors.
    pub tensors: HashMap<String, Tensor>,
    /// The training-state file, for errors.
    pub file: String,
}

/// Slot binding: `slots_per_task` consecutive slots per task, in task order.
pub fn slot_tasks(tasks: usize, per_task: usize) -> Vec<usize> {
    (0..tasks)
        .flat_map(|t| std::iter::repeat_n(t, per_task))
        .collect()
}

/// Seed of the training episodes' identities, kept apart from scan seeds.
fn training_episode_seed(seed: u64) -> u64 {
    use rand::RngCore;
    rng::stream(seed, "train-episodes", 0).next_u64()
}

/// The optimizers and the arm of a run, as at iteration 0. Training runs its forwards and
/// backwards at `threads` intra-op threads from here on (fixed, so that a run is reproducible).
fn learners(cfg: &Config, model: &Agent) -> Result<(AdamW, AdamW, Box<dyn Arm>)> {
    tch::set_num_threads(cfg.threads as i32);
    let (actor, critic) = model.optimizers(&cfg.ppo, cfg.precision)?;
    let arm = cfg
        .arm
        .build(
            model.geometry().feature_dim,
            &cfg.policy.value_hidden,
            cfg.seed,
        )
        .map_err(|e| TrainError::config("arm", e.to_string()))?;
    Ok((actor, critic, arm))
}

fn i64s(v: &[i64]) -> Tensor {
    Tensor::from_slice(v)
}

impl TrainState {
    /// A run's state at iteration 0: every slot starts its first training episode.
    pub fn fresh(cfg: &Config, suite: &dyn Suite, model: Agent) -> Result<TrainState> {
        let (actor, critic, arm) = learners(cfg, &model)?;
        let collector = Collector::new(
            suite,
            slot_tasks(suite.spec().tasks.len(), cfg.rollout.slots_per_task),
            training_episode_seed(cfg.seed),
            rng::stream(cfg.seed, "rollout", 0),
        )?;
        Ok(TrainState {
            model,
            actor,
            critic,
            arm,
            collector,
            iteration: 0,
        })
    }

    /// The training-state file's tensors.
    pub fn to_tensors(&self) -> Vec<(String, Tensor)> {
        let mut v = self.actor.state_tensors("actor");
        v.extend(self.critic.state_tensors("critic"));
        v.extend(
            self.arm
                .state_tensors()
                .into_iter()
                .map(|(n, t)| (format!("arm.{n}"), t)),
        );
        let (seed, stream, pos) = rng::state_of(&self.collector.rng);
        v.push(("rng.rollout.seed".into(), Tensor::from_slice(&seed)));
        v.push((
            "rng.rollout.pos".into(),
            i64s(&[
                stream as i64,
                (pos as u64) as i64,
                ((pos >> 64) as u64) as i64,
            ]),
        ));
        v.push(("run.iteration".into(), i64s(&[self.iteration as i64])));
        let next: Vec<i64> = self
            .collector
            .next_episode
            .iter()
            .map(|&x| x as i64)
            .collect();
        v.push(("env.next_episode".into(), i64s(&next)));
        let ad = self.collector.env.spec().act_dim as i64;
        for (i, tr) in self.collector.tracks.iter().enumerate() {
            let e = tr.episode;
            v.push((
                format!("env.slot{i:03}.episode"),
                i64s(&[e.task as i64, e.index as i64, e.seed as i64]),
            ));
            let n = tr.actions.len() as i64 / ad;
            v.push((
                format!("env.slot{i:03}.actions"),
                Tensor::from_slice(&tr.actions).view([n, ad]),
            ));
        }
        v
    }

    /// The state [`to_tensors`](Self::to_tensors) saved, over `model` (the checkpoint's
    /// weights): each slot's episode is rebuilt by resetting it and replaying its actions.
    pub fn from_tensors(
        cfg: &Config,
        suite: &dyn Suite,
        model: Agent,
        saved: &Saved,
    ) -> Result<TrainState> {
        let (mut actor, mut critic, mut arm) = learners(cfg, &model)?;
        let r = Reader(saved);
        actor.load_state(&saved.tensors, "actor", &saved.file)?;
        critic.load_state(&saved.tensors, "critic", &saved.file)?;
        let arm_state: HashMap<String, Tensor> = saved
            .tensors
            .iter()
            .filter_map(|(k, v)| {
                k.strip_prefix("arm.")
                    .map(|n| (n.to_string(), v.shallow_clone()))
            })
            .collect();
        arm.load(&saved.model_extra, &arm_state)
            .map_err(|e| r.bad(e.to_string()))?;
        let slots = slot_tasks(suite.spec().tasks.len(), cfg.rollout.slots_per_task);
        let tracks = (0..slots.len())
            .map(|i| {
                let name = format!("env.slot{i:03}.episode");
                let e: Vec<i64> = r.values(&name)?;
                if e.len() != 3 {
                    return Err(r.bad(format!("{name} must hold task, index and seed")));
                }
                Ok(SlotTrack {
                    episode: envs::EpisodeId {
                        task: e[0] as usize,
                        index: e[1] as u64,
                        seed: e[2] as u64,
                    },
                    actions: r.values(&format!("env.slot{i:03}.actions"))?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let next: Vec<i64> = r.values("env.next_episode")?;
        let iteration = r.get("run.iteration")?.int64_value(&[0]) as u64;
        let collector = Collector::restore(
            suite,
            slots,
            tracks,
            next.into_iter().map(|x| x as u64).collect(),
            training_episode_seed(cfg.seed),
            r.rng("rng.rollout")?,
        )?;
        Ok(TrainState {
            model,
            actor,
            critic,
            arm,
            collector,
            iteration,
        })
    }

    /// The checkpoint's model and training-state files, serialized.
    pub fn serialize(&self) -> Result<(Vec<u8>, Vec<u8>)> {
        let model = self.model.to_bytes(&self.arm.model_tensors())?;
        let meta = BTreeMap::from([("flowgate.format".to_string(), STATE_FORMAT.to_string())]);
        let state = weights::serialize(&self.to_tensors(), &meta)?;
        Ok((model, state))
    }

    /// Writes the checkpoint of the current iteration from its serialized files, the manifest
    /// last: it is complete only then. A complete one already there (a resume that went back past
    /// it) is kept if it holds the same bits, and refused otherwise.
    pub fn write(&self, run: &Path, model: &[u8], state: &[u8]) -> Result<()> {
        let dir = ckpt::checkpoint_dir(run, self.iteration);
        if dir.join(ckpt::MANIFEST_FILE).exists() {
            let m = ckpt::read_manifest(&dir)?;
            for (name, bytes) in [(ckpt::MODEL_FILE, model), (ckpt::TRAIN_STATE_FILE, state)] {
                if m.files.get(name).map(|d| d.sha256.as_str())
                    != Some(&ckpt::checkpoint::sha256_hex(bytes))
                {
                    return Err(TrainError::Run {
                        op: "checkpoint",
                        reason: format!(
                            "{} already holds a complete checkpoint whose {name} differs from the \
                             one this run rebuilt: the run is not deterministic",
                            dir.display()
                        ),
                    });
                }
            }
            return Ok(());
        }
        ckpt::write_checkpoint(
            &dir,
            &[(ckpt::MODEL_FILE, model), (ckpt::TRAIN_STATE_FILE, state)],
            &ckpt::CheckpointMeta {
                iteration: self.iteration,
                precision: self.model.precision().as_str().into(),
                code_version: code_version(),
                extra: serde_json::json!({
                    "arm": self.arm.kind().as_str(),
                    "slots": self.collector.slot_tasks.len(),
                }),
            },
        )?;
        Ok(())
    }

    /// Serializes and writes the checkpoint of the current iteration.
    pub fn save(&self, run: &Path) -> Result<()> {
        let (model, state) = self.serialize()?;
        self.write(run, &model, &state)
    }
}

/// Reads named tensors of a training-state file, each error naming the file and the tensor.
struct Reader<'a>(&'a Saved);

impl Reader<'_> {
    fn bad(&self, reason: String) -> TrainError {
        TrainError::File {
            path: self.0.file.clone().into(),
            reason,
        }
    }

    fn get(&self, name: &str) -> Result<&Tensor> {
        self.0
            .tensors
            .get(name)
            .ok_or_else(|| self.bad(format!("tensor {name} is missing")))
    }

    /// A tensor's elements, flattened.
    fn values<T>(&self, name: &str) -> Result<Vec<T>>
    where
        for<'t> Vec<T>: TryFrom<&'t Tensor, Error = tch::TchError>,
    {
        Vec::<T>::try_from(&self.get(name)?.flatten(0, -1))
            .map_err(|e| self.bad(format!("tensor {name}: {e}")))
    }

    /// A stream saved as `<prefix>.seed` (32 bytes) and `<prefix>.pos` (stream id, word
    /// position low and high).
    fn rng(&self, prefix: &str) -> Result<ChaCha8Rng> {
        let seed: Vec<u8> = self.values(&format!("{prefix}.seed"))?;
        let seed: [u8; 32] = seed
            .try_into()
            .map_err(|_| self.bad(format!("{prefix}.seed must hold 32 bytes")))?;
        let pos: Vec<i64> = self.values(&format!("{prefix}.pos"))?;
        if pos.len() != 3 {
            return Err(self.bad(format!("{prefix}.pos must hold 3 values")));
        }
        let word_pos = (pos[1] as u64 as u128) | ((pos[2] as u64 as u128) << 64);
        Ok(rng::restore(seed, pos[0] as u64, word_pos))
    }
}
