//! A scan records each episode's return (the sum of its rewards) and its length, whatever the
//! number of environments or threads: checked on a small suite with a dense reward whose return
//! is known in closed form, and on the built-in suite, whose sparse reward gives return 1 on
//! success and 0 otherwise.

use envs::{EnvError, EpisodeId, StepOut, Suite, SuiteSpec, TaskSpec, VecEnv};
use measure::scan::ScanKind;
use policy::optim::Precision;
use train::model::PolicyModel;
use train::scan::{scan, ScanRequest};

const OBS: usize = 4;
const ACT: usize = 2;
const HORIZON: usize = 12;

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
                reward: Dense::reward(id.task, id.index) as f32,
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

fn request(bytes: &[u8], horizon: usize, episodes: usize, envs: usize) -> ScanRequest<'_> {
    ScanRequest {
        model_bytes: bytes,
        model_label: "test model",
        precision: Precision::Fp32,
        protocol: measure::scan::Protocol {
            episodes_per_task: episodes,
            horizon,
            sigma_eval: 0.25,
            scan_seed: 3,
            noise_seed: 1,
        },
        envs,
        threads: 2,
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
fn each_episode_records_the_sum_of_its_rewards_and_its_length() {
    let suite = Dense::new();
    let bytes = model_bytes(OBS, ACT);
    let mut first = None;
    for envs in [1, 3, 8] {
        let r = scan(&suite, &request(&bytes, HORIZON, 5, envs)).unwrap();
        for t in &r.tasks {
            for o in &t.outcomes {
                let len = Dense::length(o.episode);
                // The f32 reward of each step, summed in f64 in step order.
                let step = Dense::reward(t.task, o.episode) as f32 as f64;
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
            Some(f) => assert_eq!(&outcomes, f, "envs={envs}"),
        }
    }
    // Task 0, episode 3: 6 steps of 0.25 + 3 · 0.125 = 0.625, a return of 3.75 (exact in
    // binary).
    let f = first.unwrap();
    assert_eq!(f[0][3].episode_return, Some(3.75));
    assert_eq!(f[0][3].steps, 6);
}

#[test]
fn builtin_sparse_reward_gives_return_one_on_success() {
    let suite = envs::builtin::BuiltinSuite::new(envs::builtin::BuiltinConfig {
        horizon: 60,
        ..Default::default()
    })
    .unwrap();
    let spec = Suite::spec(&suite).clone();
    let bytes = model_bytes(spec.obs_dim, spec.act_dim);
    let r = scan(&suite, &request(&bytes, 60, 2, 8)).unwrap();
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
