//! Scoring the same weights with a different number of parallel environments or threads gives
//! the same per-episode outcomes — down to the bits of each episode's final observation — and a
//! repeat scan changes only the noise. Each outcome records the episode's return (the sum of its
//! rewards) and length: checked on a small suite with a dense reward whose return is known in
//! closed form, and on the built-in suite, whose sparse reward gives return 1 on success and 0
//! otherwise.

use envs::{EnvError, EpisodeId, StepOut, Suite, SuiteSpec, TaskSpec, VecEnv};
use measure::scan::ScanKind;
use policy::optim::Precision;
use train::model::PolicyModel;
use train::scan::{scan, ScanRequest};

fn request<'a>(bytes: &'a [u8], envs: usize, threads: usize, noise_seed: u64) -> ScanRequest<'a> {
    ScanRequest {
        model_bytes: bytes,
        model_label: "test model",
        precision: Precision::Fp32,
        protocol: measure::scan::Protocol {
            episodes_per_task: 3,
            horizon: 120,
            sigma_eval: 0.25,
            scan_seed: 11,
            noise_seed,
        },
        envs,
        threads,
        instrument: String::new(),
        kind: ScanKind::Canonical,
        run: "t".into(),
        arm: "F".into(),
        seed: 0,
        iteration: 0,
        weights_sha256: String::new(),
        progress: false,
    }
}

#[test]
fn outcomes_do_not_depend_on_envs_or_threads() {
    let suite = envs::builtin::BuiltinSuite::new(envs::builtin::BuiltinConfig {
        horizon: 120,
        ..Default::default()
    })
    .unwrap();
    let spec = envs::Suite::spec(&suite).clone();
    let pc = policy::PolicyConfig {
        obs_dim: spec.obs_dim,
        act_dim: spec.act_dim,
        hidden: 64,
        depth: 2,
        prefix_dim: 32,
        value_hidden: vec![32, 16],
        ..Default::default()
    };
    let model = PolicyModel::new(&pc, Precision::Fp32, 9).unwrap();
    let bytes = model.to_bytes(&[]).unwrap();
    let outcomes = |envs, threads, noise| {
        let r = scan(&suite, &request(&bytes, envs, threads, noise)).unwrap();
        assert_eq!(r.tasks.len(), spec.tasks.len());
        r.tasks.into_iter().map(|t| t.outcomes).collect::<Vec<_>>()
    };
    let reference = outcomes(8, 1, 1);
    assert!(reference
        .iter()
        .flatten()
        .all(|o| !o.final_obs_digest.is_empty()));
    for (envs, threads) in [(1, 1), (3, 2), (16, 2), (24, 1)] {
        assert_eq!(
            outcomes(envs, threads, 1),
            reference,
            "envs={envs} threads={threads}"
        );
    }
    // A repeat scan (another noise seed) starts from the same states but samples other noise.
    let repeat = outcomes(8, 2, 2);
    assert_ne!(repeat, reference);
}

const OBS: usize = 4;
const ACT: usize = 2;
/// The horizon of `request`'s protocol.
const HORIZON: usize = 120;

/// Task `k`, episode `e` pays `0.25 · (k + 1) + 0.125 · e` on every step and ends (a terminal
/// state, not a success) after `3 + e` steps, or at the time limit.
struct Dense {
    spec: SuiteSpec,
}

impl Dense {
    fn new() -> Dense {
        Dense {
            spec: SuiteSpec {
                name: "dense".into(),
                obs_dim: OBS,
                act_dim: ACT,
                horizon: HORIZON,
                success_hold: 1,
                tasks: (0..2)
                    .map(|k| TaskSpec {
                        name: format!("d{k}"),
                        instruction: format!("walk {k}"),
                    })
                    .collect(),
                cameras: Vec::new(),
            },
        }
    }

    fn reward(task: usize, episode: u64) -> f64 {
        0.25 * (task + 1) as f64 + 0.125 * episode as f64
    }

    fn length(episode: u64) -> usize {
        (3 + episode as usize).min(HORIZON)
    }
}

struct DenseEnv {
    spec: SuiteSpec,
    tasks: Vec<usize>,
    state: Vec<Option<(EpisodeId, usize)>>,
}

impl VecEnv for DenseEnv {
    fn spec(&self) -> &SuiteSpec {
        &self.spec
    }
    fn num_slots(&self) -> usize {
        self.tasks.len()
    }
    fn slot_task(&self, slot: usize) -> usize {
        self.tasks[slot]
    }
    fn reset(&mut self, slot: usize, episode: EpisodeId) -> Result<(), EnvError> {
        self.state[slot] = Some((episode, 0));
        Ok(())
    }
    fn observe(&self, slot: usize, out: &mut [f32]) -> Result<(), EnvError> {
        let (id, t) = self.state[slot].expect("reset before observe");
        out.copy_from_slice(&[id.task as f32, id.index as f32, t as f32, 1.0]);
        Ok(())
    }
    fn step(
        &mut self,
        slots: &[usize],
        _actions: &[f32],
        out: &mut [StepOut],
    ) -> Result<(), EnvError> {
        for (j, &s) in slots.iter().enumerate() {
            let (id, t) = self.state[s].as_mut().expect("reset before step");
            *t += 1;
            let end = *t >= Dense::length(id.index);
            out[j] = StepOut {
                reward: Dense::reward(id.task, id.index),
                truncated: end,
                env_terminal: end && *t < HORIZON,
                ..StepOut::default()
            };
        }
        Ok(())
    }
    fn expert(&mut self, _slots: &[usize], _out: &mut [f32]) -> Result<(), EnvError> {
        Err(EnvError::NoExpert {
            env: "dense".into(),
        })
    }
}

impl Suite for Dense {
    fn spec(&self) -> &SuiteSpec {
        &self.spec
    }
    fn make(&self, slot_tasks: &[usize]) -> Result<Box<dyn VecEnv>, EnvError> {
        Ok(Box::new(DenseEnv {
            spec: self.spec.clone(),
            tasks: slot_tasks.to_vec(),
            state: vec![None; slot_tasks.len()],
        }))
    }
}

fn model_bytes(obs_dim: usize, act_dim: usize) -> Vec<u8> {
    let pc = policy::PolicyConfig {
        obs_dim,
        act_dim,
        hidden: 32,
        depth: 1,
        prefix_dim: 16,
        value_hidden: vec![16],
        ..Default::default()
    };
    PolicyModel::new(&pc, Precision::Fp32, 5)
        .unwrap()
        .to_bytes(&[])
        .unwrap()
}

#[test]
fn each_episode_records_the_sum_of_its_rewards_and_its_length() {
    let suite = Dense::new();
    let bytes = model_bytes(OBS, ACT);
    let mut first = None;
    for (envs, threads) in [(1, 1), (3, 2), (8, 2)] {
        let r = scan(&suite, &request(&bytes, envs, threads, 1)).unwrap();
        for t in &r.tasks {
            for o in &t.outcomes {
                let len = Dense::length(o.episode);
                // The reward of each step, summed in f64 in step order.
                let step = Dense::reward(t.task, o.episode);
                let want: f64 = (0..len).map(|_| step).sum();
                assert_eq!(o.steps, len, "task {} episode {}", t.task, o.episode);
                assert_eq!(
                    o.episode_return,
                    Some(want),
                    "task {} episode {}",
                    t.task,
                    o.episode
                );
                assert!(!o.success);
            }
        }
        let outcomes: Vec<_> = r.tasks.into_iter().map(|t| t.outcomes).collect();
        match &first {
            None => first = Some(outcomes),
            Some(f) => assert_eq!(&outcomes, f, "envs={envs} threads={threads}"),
        }
    }
    // Task 1, episode 2: 5 steps of 0.25 · 2 + 0.125 · 2 = 0.75, a return of 3.75 (exact in
    // binary).
    let f = first.unwrap();
    assert_eq!(f[1][2].episode_return, Some(3.75));
    assert_eq!(f[1][2].steps, 5);
}

#[test]
fn builtin_sparse_reward_gives_return_one_on_success() {
    let suite = envs::builtin::BuiltinSuite::new(envs::builtin::BuiltinConfig {
        horizon: HORIZON,
        ..Default::default()
    })
    .unwrap();
    let spec = Suite::spec(&suite).clone();
    let bytes = model_bytes(spec.obs_dim, spec.act_dim);
    let r = scan(&suite, &request(&bytes, 8, 2, 1)).unwrap();
    for t in &r.tasks {
        for o in &t.outcomes {
            let want = if o.success { 1.0 } else { 0.0 };
            assert_eq!(
                o.episode_return,
                Some(want),
                "{} episode {}",
                t.name,
                o.episode
            );
        }
    }
    // The record carries the returns through JSON under the key `return`.
    let text = serde_json::to_string(&r).unwrap();
    assert!(text.contains("\"return\":0.0") || text.contains("\"return\":1.0"));
    let back: measure::scan::ScanRecord = serde_json::from_str(&text).unwrap();
    assert_eq!(back, r);
}
