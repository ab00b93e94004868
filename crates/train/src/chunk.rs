//! Executing one sampled action chunk, shared by training rollouts and canonical scans.
//!
//! The policy samples a chunk of C padded actions per row; the first H of them, over the
//! controlled dimensions, run open loop (paper §3.1: "the first H = 5 steps … are executed open
//! loop and form the action a_t"). A row stops at the step its episode ends; the caller decides
//! what happens next (a rollout resets the slot after truncation compensation, a scan records the
//! episode's outcome and claims the next one). Whether an ended episode succeeded is
//! [`envs::StepOut::success`], for both.

use envs::{StepOut, VecEnv};

use crate::error::Result;

/// Where row r's action of chunk step h sits in the sampler's flat `[B, C, D]` output, and how
/// many of the chunk's steps run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChunkLayout {
    /// C: actions per chunk.
    pub chunk: usize,
    /// D: padded action width.
    pub pad_dim: usize,
    /// The controlled dimensions (the first `act_dim` of D).
    pub act_dim: usize,
    /// H: chunk steps executed open loop.
    pub exec_steps: usize,
}

impl ChunkLayout {
    /// The layout of a policy's chunks on an env.
    pub fn of(policy: &policy::PolicyConfig, act_dim: usize) -> ChunkLayout {
        ChunkLayout {
            chunk: policy.chunk,
            pad_dim: policy.pad_dim,
            act_dim,
            exec_steps: policy.exec_steps,
        }
    }

    /// The layout of a policy of any class's chunks on an env.
    pub fn of_geometry(g: &policy::ChainGeometry, act_dim: usize) -> ChunkLayout {
        ChunkLayout {
            chunk: g.chunk,
            pad_dim: g.pad_dim,
            act_dim,
            exec_steps: g.exec_steps,
        }
    }
}

/// What executing one chunk did, per row.
#[derive(Debug, Clone, PartialEq)]
pub struct Executed {
    /// The reward of each executed step, in order: H of them, or fewer when the episode ended.
    /// Each caller sums them in its own precision and order (a rollout's r_t in f32, a scan's
    /// episode return in f64 from the episode's first step).
    pub rewards: Vec<Vec<f64>>,
    /// The step output that ended the row's episode, if it ended.
    pub ended: Vec<Option<StepOut>>,
}

/// Runs the first H actions of each row's chunk on env slot `slots[row]`, open loop, each action
/// clamped to [−1, 1]. `action` is the sampler's `[B, C, D]` output flattened; `on_action(row,
/// a)` sees every executed (clamped) action, in order.
pub fn execute(
    env: &mut dyn VecEnv,
    slots: &[usize],
    action: &[f32],
    layout: ChunkLayout,
    mut on_action: impl FnMut(usize, &[f32]),
) -> Result<Executed> {
    let n = slots.len();
    let (ch, pd, ad) = (layout.chunk, layout.pad_dim, layout.act_dim);
    let mut done = Executed {
        rewards: vec![Vec::with_capacity(layout.exec_steps); n],
        ended: vec![None; n],
    };
    let mut outs = vec![StepOut::default(); n];
    let mut running: Vec<usize> = (0..n).collect();
    for h in 0..layout.exec_steps {
        if running.is_empty() {
            break;
        }
        let on: Vec<usize> = running.iter().map(|&r| slots[r]).collect();
        let mut acts = Vec::with_capacity(running.len() * ad);
        for &r in &running {
            let base = (r * ch + h) * pd;
            acts.extend(action[base..base + ad].iter().map(|a| a.clamp(-1.0, 1.0)));
        }
        let m = running.len();
        env.step(&on, &acts, &mut outs[..m])?;
        let mut still = Vec::with_capacity(m);
        for (j, &r) in running.iter().enumerate() {
            on_action(r, &acts[j * ad..(j + 1) * ad]);
            done.rewards[r].push(outs[j].reward);
            if outs[j].done() {
                done.ended[r] = Some(outs[j]);
            } else {
                still.push(r);
            }
        }
        running = still;
    }
    Ok(done)
}
