//! The [`VecEnv`] face of a [`BridgeEnv`]: reset, step and expert as requests to the workers
//! hosting the slots, and the suite's episode rule over each step's raw result.

use std::collections::BTreeMap;

use super::exchange::Fault;
use super::{BridgeEnv, Slot};
use crate::bridge::link::LinkError;
use crate::bridge::protocol::{self, Reply, Request, Stepped, NO_VARIATION};
use crate::bridge::{variation_of, RewardMode};
use crate::{episode_seed, EnvError, EpisodeId, StepCheck, StepOut, SuiteSpec, VecEnv};

/// One worker's share of a step call: positions in the call, its own slot ids, the actions
/// (moved into its STEP request when it is sent).
type StepBatch = (Vec<usize>, Vec<u32>, Vec<f32>);

const FAILED: StepOut = StepOut {
    reward: 0.0,
    terminated: false,
    truncated: true,
    failed: true,
    env_terminal: false,
};

/// A step whose simulator failed under the episode (`FLAG_FAILED`: e.g. MuJoCo's solver
/// diverged and MuJoCo reset its data). Unlike a dead worker ([`FAILED`]) this is deterministic
/// — the same initial state and actions fail at the same step on every run — so it is the
/// episode's outcome, a non-success, and a scan holding it stays complete; its final state is
/// not the episode's, so it is terminal (nothing is bootstrapped from it), as a fall is.
const SIM_FAILED: StepOut = StepOut {
    reward: 0.0,
    terminated: false,
    truncated: true,
    failed: false,
    env_terminal: true,
};

/// A step call's replies, sorted: the rows by position in the call, and the workers whose
/// link died or hung.
struct StepReplies {
    rows: Vec<(usize, Stepped)>,
    dead: Vec<(usize, LinkError)>,
}

impl VecEnv for BridgeEnv {
    fn spec(&self) -> &SuiteSpec {
        &self.def.spec
    }

    fn num_slots(&self) -> usize {
        self.slots.len()
    }

    fn slot_task(&self, slot: usize) -> usize {
        self.slots[slot].task
    }

    fn reset(&mut self, slot: usize, episode: EpisodeId) -> Result<(), EnvError> {
        let s = self.slot_ref(slot)?;
        let name = &self.def.spec.name;
        let tasks = self.def.spec.tasks.len();
        if episode.task >= tasks {
            return Err(EnvError::NoSuchTask {
                env: name.clone(),
                task: episode.task,
                tasks,
            });
        }
        if episode.task != s.task {
            return Err(EnvError::WrongTask {
                env: name.clone(),
                slot,
                bound: s.task,
                asked: episode.task,
            });
        }
        let (w, local) = (s.worker, s.local);
        let (seed, variation) = self.reset_args(episode);
        loop {
            let req = Request::Reset(vec![(local, seed, variation)]);
            let (_, r) = self.exchange(vec![(w, req)]).pop().expect("one reply");
            let pick = |r: Reply| match r {
                Reply::Obs(rows) => Ok(rows),
                other => Err(other),
            };
            match self.answer(w, "reset", r, pick)? {
                Ok(rows) => {
                    self.check_rows(w, "OBS", rows.iter().map(|r| r.slot), &[local])?;
                    let row = rows.into_iter().next().expect("one row");
                    self.check_obs(slot, &row.obs, &row.frames)?;
                    let s = &mut self.slots[slot];
                    s.obs = row.obs;
                    s.frames = row.frames;
                    s.episode = Some(episode);
                    s.steps = 0;
                    s.streak = 0;
                    s.done = false;
                    s.lost = false;
                    return Ok(());
                }
                // A reset holds no episode state: restart the worker and try again.
                Err(e) => self.restart(w, "reset", e, &[])?,
            }
        }
    }

    fn observe(&self, slot: usize, out: &mut [f32]) -> Result<(), EnvError> {
        let s = self.slot_ref(slot)?;
        if out.len() != self.def.spec.obs_dim {
            return Err(EnvError::Shape {
                env: self.def.spec.name.clone(),
                what: "observation",
                got: out.len(),
                expected: self.def.spec.obs_dim,
            });
        }
        if s.episode.is_none() {
            return Err(EnvError::NotReset {
                env: self.def.spec.name.clone(),
                slot,
            });
        }
        out.copy_from_slice(&s.obs);
        Ok(())
    }

    fn observe_images(&self, slot: usize, out: &mut [u8]) -> Result<(), EnvError> {
        crate::check_image_buffer(&self.def.spec, slot, self.slots.len(), out.len())?;
        let s = &self.slots[slot];
        if s.episode.is_none() {
            return Err(EnvError::NotReset {
                env: self.def.spec.name.clone(),
                slot,
            });
        }
        out.copy_from_slice(&s.frames);
        Ok(())
    }

    fn step(
        &mut self,
        slots: &[usize],
        actions: &[f32],
        out: &mut [StepOut],
    ) -> Result<(), EnvError> {
        self.check_step(slots, actions, out.len())?;
        let mut per_worker = self.step_batches(slots, actions, out);
        let reqs = step_requests(&mut per_worker, self.def.spec.act_dim);
        let replies = self.exchange(reqs);
        let sorted = self.sort_stepped(slots, &per_worker, replies)?;
        for (j, row) in sorted.rows {
            let slot = slots[j];
            out[j] = self.finish(slot, row.reward, row.flags);
            if row.flags & protocol::FLAG_FAILED != 0 {
                self.record_failure(slot);
            }
            self.slots[slot].obs = row.obs;
            self.slots[slot].frames = row.frames;
        }
        for (w, e) in sorted.dead {
            let js = &per_worker[&w].0;
            let now: Vec<usize> = js.iter().map(|&j| slots[j]).collect();
            for &j in js {
                out[j] = FAILED;
            }
            self.restart(w, "step", e, &now)?;
        }
        Ok(())
    }

    fn expert(&mut self, slots: &[usize], out: &mut [f32]) -> Result<(), EnvError> {
        let ad = self.def.spec.act_dim;
        if !self.def.has_expert {
            return Err(EnvError::NoExpert {
                env: self.def.spec.name.clone(),
            });
        }
        if out.len() != slots.len() * ad {
            return Err(EnvError::Shape {
                env: self.def.spec.name.clone(),
                what: "expert actions",
                got: out.len(),
                expected: slots.len() * ad,
            });
        }
        for &slot in slots {
            if self.slot_ref(slot)?.episode.is_none() {
                return Err(EnvError::NotReset {
                    env: self.def.spec.name.clone(),
                    slot,
                });
            }
        }
        let mut per_worker: BTreeMap<usize, (Vec<usize>, Vec<u32>)> = BTreeMap::new();
        for (j, &slot) in slots.iter().enumerate() {
            let s = &self.slots[slot];
            // A lost episode ends at its next step whatever it does; any action will do.
            out[j * ad..(j + 1) * ad].fill(0.0);
            if !s.lost {
                let e = per_worker.entry(s.worker).or_default();
                e.0.push(j);
                e.1.push(s.local);
            }
        }
        let reqs = per_worker
            .iter()
            .map(|(&w, (_, locals))| (w, Request::Expert(locals.clone())))
            .collect();
        let replies = self.exchange(reqs);
        let mut dead = Vec::new();
        for (w, r) in replies {
            let (js, locals) = &per_worker[&w];
            let pick = |r: Reply| match r {
                Reply::Actions(rows) => Ok(rows),
                other => Err(other),
            };
            match self.answer(w, "expert", r, pick)? {
                Ok(rows) => {
                    self.check_rows(w, "ACTIONS", rows.iter().map(|r| r.0), locals)?;
                    for (&j, (_, a)) in js.iter().zip(rows) {
                        if a.len() != ad || a.iter().any(|v| !v.is_finite()) {
                            return Err(EnvError::Other {
                                env: self.env_name(slots[j]),
                                message: format!(
                                    "expert action for slot {} is {a:?}, expected {ad} finite numbers",
                                    slots[j]
                                ),
                            });
                        }
                        for (o, v) in out[j * ad..(j + 1) * ad].iter_mut().zip(a) {
                            *o = v.clamp(-1.0, 1.0);
                        }
                    }
                }
                Err(e) => dead.push((w, e)),
            }
        }
        for (w, e) in dead {
            self.restart(w, "expert", e, &[])?;
        }
        Ok(())
    }
}

impl BridgeEnv {
    /// Everything is checked before anything is sent: an error leaves the env unchanged.
    fn check_step(
        &mut self,
        slots: &[usize],
        actions: &[f32],
        outs: usize,
    ) -> Result<(), EnvError> {
        let mut check = std::mem::replace(&mut self.check, StepCheck::new(0, 0));
        let checked = check.check(
            &self.def.spec.name,
            slots,
            actions,
            outs,
            |s| (self.slots[s].episode.is_some(), self.slots[s].done),
            |s| self.env_name(s),
        );
        self.check = check;
        checked
    }

    /// Each worker's share of a step call, its slots in call order. A lost slot (its worker
    /// died mid-episode) gets no request: its episode ends here as failed.
    fn step_batches(
        &mut self,
        slots: &[usize],
        actions: &[f32],
        out: &mut [StepOut],
    ) -> BTreeMap<usize, StepBatch> {
        let ad = self.def.spec.act_dim;
        let mut per_worker: BTreeMap<usize, StepBatch> = BTreeMap::new();
        for (j, &slot) in slots.iter().enumerate() {
            let s = &mut self.slots[slot];
            if s.lost {
                out[j] = FAILED;
                s.lost = false;
                s.done = true;
                continue;
            }
            let e = per_worker.entry(s.worker).or_default();
            e.0.push(j);
            e.1.push(s.local);
            e.2.extend_from_slice(&actions[j * ad..(j + 1) * ad]);
        }
        per_worker
    }

    /// Checks each worker's STEPPED reply (its slots, in order, each a valid observation); a
    /// worker that answered counts towards its healthy run.
    fn sort_stepped(
        &mut self,
        slots: &[usize],
        per_worker: &BTreeMap<usize, StepBatch>,
        replies: Vec<(usize, Result<Reply, Fault>)>,
    ) -> Result<StepReplies, EnvError> {
        let mut sorted = StepReplies {
            rows: Vec::new(),
            dead: Vec::new(),
        };
        for (w, r) in replies {
            let (js, locals, _) = &per_worker[&w];
            let pick = |r: Reply| match r {
                Reply::Stepped(rows) => Ok(rows),
                other => Err(other),
            };
            match self.answer(w, "step", r, pick)? {
                Ok(rows) => {
                    self.check_rows(w, "STEPPED", rows.iter().map(|r| r.slot), locals)?;
                    for (&j, row) in js.iter().zip(rows) {
                        self.check_obs(slots[j], &row.obs, &row.frames)?;
                        sorted.rows.push((j, row));
                    }
                    self.stepped_ok(w);
                }
                Err(e) => sorted.dead.push((w, e)),
            }
        }
        Ok(sorted)
    }

    fn reset_args(&self, episode: EpisodeId) -> (u64, u32) {
        (
            episode_seed(&self.def.spec.name, episode, 0),
            variation_of(&self.def, &self.cfg, episode).unwrap_or(NO_VARIATION),
        )
    }

    /// The rule of the suite over one step's raw result.
    fn finish(&mut self, slot: usize, env_reward: f32, flags: u8) -> StepOut {
        let rule = Rule {
            hold: self.def.spec.success_hold as u32,
            horizon: self.def.spec.horizon as u32,
            mode: self.def.reward,
        };
        rule.apply(&mut self.slots[slot], env_reward, flags)
    }
}

/// A suite's episode rule: success once the predicate held `hold` consecutive steps, else
/// truncation at `horizon` or at the env's own end; a step the worker reports failed (its
/// simulator failed under the episode) ends it as [`SIM_FAILED`].
#[derive(Debug, Clone, Copy)]
struct Rule {
    hold: u32,
    horizon: u32,
    mode: RewardMode,
}

impl Rule {
    fn apply(self, s: &mut Slot, env_reward: f32, flags: u8) -> StepOut {
        s.steps += 1;
        if flags & protocol::FLAG_FAILED != 0 {
            // The worker's simulator failed under the episode (e.g. MuJoCo reset its data): what
            // the other bits say describes a simulator that is no longer the episode's.
            s.streak = 0;
            s.done = true;
            return SIM_FAILED;
        }
        s.streak = if flags & protocol::FLAG_SUCCESS != 0 {
            s.streak + 1
        } else {
            0
        };
        let terminated = s.streak >= self.hold;
        let env_terminal = !terminated && flags & protocol::FLAG_TERMINATED != 0;
        let truncated = !terminated
            && (env_terminal || flags & protocol::FLAG_TRUNCATED != 0 || s.steps >= self.horizon);
        s.done = terminated || truncated;
        StepOut {
            reward: match self.mode {
                RewardMode::Sparse => f64::from(u8::from(terminated)),
                // The protocol carries rewards as f32.
                RewardMode::Env => f64::from(env_reward),
            },
            terminated,
            truncated,
            failed: false,
            env_terminal,
        }
    }
}

/// One STEP request per worker batch; the batch's actions move into it.
fn step_requests(per_worker: &mut BTreeMap<usize, StepBatch>, ad: usize) -> Vec<(usize, Request)> {
    per_worker
        .iter_mut()
        .map(|(&w, (_, locals, acts))| {
            (
                w,
                Request::Step {
                    slots: locals.clone(),
                    act_dim: ad as u32,
                    actions: std::mem::take(acts),
                },
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bridge::protocol::{FLAG_FAILED, FLAG_SUCCESS, FLAG_TERMINATED, FLAG_TRUNCATED};

    fn slot() -> Slot {
        Slot::new(0, 0, 0, 0)
    }

    const RULE: Rule = Rule {
        hold: 3,
        horizon: 10,
        mode: RewardMode::Env,
    };

    #[test]
    fn a_failed_simulator_ends_the_episode_as_a_terminal_non_success_whatever_else_it_says() {
        for other in [
            0,
            FLAG_SUCCESS,
            FLAG_TERMINATED,
            FLAG_TRUNCATED,
            FLAG_SUCCESS | FLAG_TERMINATED | FLAG_TRUNCATED,
        ] {
            for mode in [RewardMode::Sparse, RewardMode::Env] {
                let rule = Rule { mode, ..RULE };
                let mut s = slot();
                // Two successful steps: one more would complete the hold of 3.
                for _ in 0..2 {
                    assert!(!rule.apply(&mut s, 1.0, FLAG_SUCCESS).done());
                }
                let out = rule.apply(&mut s, 7.5, FLAG_FAILED | other);
                assert_eq!(
                    out,
                    StepOut {
                        reward: 0.0,
                        terminated: false,
                        truncated: true,
                        failed: false,
                        env_terminal: true,
                    },
                    "flags {:#b}",
                    FLAG_FAILED | other
                );
                assert!(!out.success());
                assert!(s.done && s.streak == 0 && s.steps == 3);
            }
        }
    }

    #[test]
    fn without_the_failed_bit_the_rule_is_hold_then_horizon() {
        let mut s = slot();
        let outs: Vec<StepOut> = (0..3)
            .map(|_| RULE.apply(&mut s, 0.5, FLAG_SUCCESS))
            .collect();
        assert!(outs[..2].iter().all(|o| !o.done()));
        assert!(outs[2].terminated && outs[2].success() && !outs[2].failed);
        assert_eq!(outs[2].reward, 0.5);
        let mut s = slot();
        let outs: Vec<StepOut> = (0..10).map(|_| RULE.apply(&mut s, 0.0, 0)).collect();
        assert!(outs[..9].iter().all(|o| !o.done()));
        assert!(outs[9].truncated && !outs[9].failed && !outs[9].env_terminal);
        let out = RULE.apply(&mut slot(), 0.0, FLAG_TERMINATED);
        assert!(out.truncated && out.env_terminal && !out.failed);
    }
}
