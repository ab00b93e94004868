//! Demonstrations from the suite's scripted experts.
//!
//! The expert acts on the slot's privileged state; Gaussian noise of std `expert_noise` is added
//! to the *executed* action so the demonstrations visit perturbed states, while the recorded label
//! stays the expert's clean action there (DART-style). Only successful episodes are kept.

use envs::{EpisodeId, StepOut, Suite};
use rand_chacha::ChaCha8Rng;

use crate::error::Result;
use crate::rng;

/// One demonstration: `steps` observations and the expert's clean actions at them.
#[derive(Debug, Clone)]
pub struct Demo {
    pub task: usize,
    pub episode: u64,
    pub steps: usize,
    /// `[steps, obs_dim]` row-major.
    pub obs: Vec<f32>,
    /// `[steps, act_dim]` row-major, in [-1, 1].
    pub actions: Vec<f32>,
    /// `[steps, image_bytes]` camera frames at the observations (`SuiteSpec::cameras` in
    /// order), recorded only for a policy that reads them ([`collect_with_images`]).
    pub images: Vec<u8>,
}

#[derive(Debug, Clone)]
pub struct DemoSet {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub demos: Vec<Demo>,
    /// Episodes attempted and kept (successful) per task.
    pub attempted: Vec<usize>,
    pub kept: Vec<usize>,
}

impl DemoSet {
    /// No demonstrations of any task of `spec`.
    pub fn empty(spec: &envs::SuiteSpec) -> DemoSet {
        DemoSet {
            obs_dim: spec.obs_dim,
            act_dim: spec.act_dim,
            demos: Vec::new(),
            attempted: vec![0; spec.tasks.len()],
            kept: vec![0; spec.tasks.len()],
        }
    }

    pub fn samples(&self) -> usize {
        self.demos.iter().map(|d| d.steps).sum()
    }
}

/// Collects up to `per_task[k]` successful demonstrations of task k, trying at most
/// `3·per_task[k]` episodes. Episode `e` of task `k` has identity (k, e, `seed`); the action noise of
/// that episode is its own stream, so the set does not depend on how slots are batched.
pub fn collect(suite: &dyn Suite, per_task: &[usize], noise: f64, seed: u64) -> Result<DemoSet> {
    collect_with_images(suite, per_task, noise, seed, false)
}

/// [`collect`], recording each observation's camera frames too when `images` is set (the
/// episodes and actions are the same either way: rendering reads the state, never changes it).
pub fn collect_with_images(
    suite: &dyn Suite,
    per_task: &[usize],
    noise: f64,
    seed: u64,
    images: bool,
) -> Result<DemoSet> {
    let spec = suite.spec().clone();
    let (od, ad) = (spec.obs_dim, spec.act_dim);
    let mut demos = Vec::new();
    let mut attempted = vec![0; spec.tasks.len()];
    let mut kept = vec![0; spec.tasks.len()];
    if per_task.len() != spec.tasks.len() {
        return Err(crate::error::TrainError::Run {
            op: "demos",
            reason: format!("{} budgets for {} tasks", per_task.len(), spec.tasks.len()),
        });
    }
    for task in 0..spec.tasks.len() {
        let want = per_task[task];
        let max_attempts = 3 * want;
        // Waves of `per_task` episodes until enough succeeded.
        let mut next_index = 0u64;
        while kept[task] < want && (next_index as usize) < max_attempts {
            let wave = (want - kept[task]).min(max_attempts - next_index as usize);
            let traces = run_wave(suite, task, next_index, wave, (noise, seed), images)?;
            next_index += wave as u64;
            attempted[task] += wave;
            for (tr, success) in traces {
                if success && kept[task] < want {
                    kept[task] += 1;
                    demos.push(tr);
                }
            }
        }
    }
    Ok(DemoSet {
        obs_dim: od,
        act_dim: ad,
        demos,
        attempted,
        kept,
    })
}

/// Runs episodes `first..first + wave` of `task` under the scripted expert, one per slot, with
/// the executed action noised by each episode's own stream (labels stay clean); returns each
/// trace and whether it succeeded.
fn run_wave(
    suite: &dyn Suite,
    task: usize,
    first: u64,
    wave: usize,
    (noise, seed): (f64, u64),
    images: bool,
) -> Result<Vec<(Demo, bool)>> {
    let spec = suite.spec();
    let (od, ad) = (spec.obs_dim, spec.act_dim);
    let slots: Vec<usize> = (0..wave).collect();
    let mut env = suite.make(&vec![task; wave])?;
    let mut rngs: Vec<ChaCha8Rng> = Vec::with_capacity(wave);
    let mut traces: Vec<Demo> = Vec::with_capacity(wave);
    for s in 0..wave {
        let episode = first + s as u64;
        env.reset(
            s,
            EpisodeId {
                task,
                index: episode,
                seed,
            },
        )?;
        rngs.push(rng::stream(
            seed,
            "demo-noise",
            (task as u64) << 32 | episode,
        ));
        traces.push(Demo {
            task,
            episode,
            steps: 0,
            obs: Vec::new(),
            actions: Vec::new(),
            images: Vec::new(),
        });
    }
    let mut active: Vec<usize> = slots;
    let mut success = vec![false; wave];
    let mut obs = vec![0f32; od];
    let mut frame = vec![0u8; if images { spec.image_bytes() } else { 0 }];
    let mut clean = vec![0f32; wave * ad];
    let mut outs = vec![StepOut::default(); wave];
    while !active.is_empty() {
        let n = active.len();
        env.expert(&active, &mut clean[..n * ad])?;
        let mut exec = clean[..n * ad].to_vec();
        for (j, &s) in active.iter().enumerate() {
            env.observe(s, &mut obs)?;
            let tr = &mut traces[s];
            tr.obs.extend_from_slice(&obs);
            if images {
                env.observe_images(s, &mut frame)?;
                tr.images.extend_from_slice(&frame);
            }
            tr.actions.extend_from_slice(&clean[j * ad..(j + 1) * ad]);
            tr.steps += 1;
            if noise > 0.0 {
                let z = rng::normals(&mut rngs[s], ad);
                for (a, z) in exec[j * ad..(j + 1) * ad].iter_mut().zip(z) {
                    *a = (*a + noise as f32 * z).clamp(-1.0, 1.0);
                }
            }
        }
        env.step(&active, &exec, &mut outs[..n])?;
        let mut still = Vec::with_capacity(n);
        for (j, &s) in active.iter().enumerate() {
            if outs[j].success() {
                success[s] = true;
            }
            if !outs[j].done() {
                still.push(s);
            }
        }
        active = still;
    }
    Ok(traces.into_iter().zip(success).collect())
}
