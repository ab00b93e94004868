//! The five locomotion tasks: what each `-v5` env of gymnasium 1.4.0 observes, rewards and
//! ends on, written out term by term (`gymnasium/envs/mujoco/{hopper,walker2d,half_cheetah,ant,
//! humanoid}_v5.py` with their default arguments).
//!
//! Floating-point order follows gymnasium's where it matters for bit parity: the reward is
//! `(forward + healthy) - (ctrl + contact)` and every `np.sum` is numpy's pairwise sum
//! ([`np_sum`]).

use serde::{Deserialize, Serialize};

/// One of gymnasium's MuJoCo locomotion envs, `-v5` semantics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Locomotion {
    Hopper,
    Walker2d,
    HalfCheetah,
    Ant,
    Humanoid,
}

/// How the initial velocities are perturbed (positions are always uniform in ±scale).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VelNoise {
    /// `uniform(-scale, scale)` per dof (Hopper, Walker2d, Humanoid).
    Uniform,
    /// `scale * standard_normal()` per dof (HalfCheetah, Ant).
    Normal,
}

/// Where the forward progress is read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress {
    /// `qpos[0]`, the root slider (planar models).
    RootX,
    /// `xpos[body]`, x and y (Ant's torso, body 1).
    BodyXy(usize),
    /// The mass-weighted mean of every body's `xipos` (Humanoid), x and y.
    MassCenterXy,
}

/// The env's own constants (gymnasium's default constructor arguments).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskDef {
    /// gymnasium id.
    pub id: &'static str,
    /// Model file name inside gymnasium's `envs/mujoco/assets`.
    pub xml_file: &'static str,
    pub frame_skip: usize,
    pub reset_noise_scale: f64,
    pub vel_noise: VelNoise,
    /// Leading qpos entries left out of the observation (the root's x, or x and y).
    pub skipped_qpos: usize,
    /// `Some(c)`: observed velocities are clipped to [-c, c] (Hopper, Walker2d).
    pub obs_vel_clip: Option<f64>,
    pub progress: Progress,
    pub forward_reward_weight: f64,
    pub ctrl_cost_weight: f64,
    pub contact_cost_weight: f64,
    /// Per-step reward while healthy (0 for HalfCheetah, which never terminates).
    pub healthy_reward: f64,
    /// Natural-language instruction given to the policy.
    pub instruction: &'static str,
}

impl Locomotion {
    pub const ALL: [Locomotion; 5] = [
        Locomotion::Hopper,
        Locomotion::Walker2d,
        Locomotion::HalfCheetah,
        Locomotion::Ant,
        Locomotion::Humanoid,
    ];

    /// The gymnasium id (`Hopper-v5`, …), also the task's name.
    pub fn id(self) -> &'static str {
        self.def().id
    }

    /// The task for a gymnasium id.
    pub fn from_id(id: &str) -> Option<Locomotion> {
        Locomotion::ALL.into_iter().find(|t| t.id() == id)
    }

    pub fn def(self) -> TaskDef {
        let base = TaskDef {
            id: "",
            xml_file: "",
            frame_skip: 4,
            reset_noise_scale: 5e-3,
            vel_noise: VelNoise::Uniform,
            skipped_qpos: 1,
            obs_vel_clip: Some(10.0),
            progress: Progress::RootX,
            forward_reward_weight: 1.0,
            ctrl_cost_weight: 1e-3,
            contact_cost_weight: 0.0,
            healthy_reward: 1.0,
            instruction: "",
        };
        match self {
            Locomotion::Hopper => TaskDef {
                id: "Hopper-v5",
                xml_file: "hopper.xml",
                instruction: "hop forward as fast as possible without falling",
                ..base
            },
            Locomotion::Walker2d => TaskDef {
                id: "Walker2d-v5",
                xml_file: "walker2d_v5.xml",
                instruction: "walk forward as fast as possible without falling",
                ..base
            },
            Locomotion::HalfCheetah => TaskDef {
                id: "HalfCheetah-v5",
                xml_file: "half_cheetah.xml",
                frame_skip: 5,
                reset_noise_scale: 0.1,
                vel_noise: VelNoise::Normal,
                obs_vel_clip: None,
                ctrl_cost_weight: 0.1,
                healthy_reward: 0.0,
                instruction: "run forward as fast as possible",
                ..base
            },
            Locomotion::Ant => TaskDef {
                id: "Ant-v5",
                xml_file: "ant.xml",
                frame_skip: 5,
                reset_noise_scale: 0.1,
                vel_noise: VelNoise::Normal,
                skipped_qpos: 2,
                obs_vel_clip: None,
                progress: Progress::BodyXy(1),
                ctrl_cost_weight: 0.5,
                contact_cost_weight: 5e-4,
                instruction: "walk forward as fast as possible without flipping over",
                ..base
            },
            Locomotion::Humanoid => TaskDef {
                id: "Humanoid-v5",
                xml_file: "humanoid.xml",
                frame_skip: 5,
                reset_noise_scale: 1e-2,
                skipped_qpos: 2,
                obs_vel_clip: None,
                progress: Progress::MassCenterXy,
                forward_reward_weight: 1.25,
                ctrl_cost_weight: 0.1,
                contact_cost_weight: 5e-7,
                healthy_reward: 5.0,
                instruction: "walk forward as fast as possible without falling",
                ..base
            },
        }
    }

    /// The model's MJCF text (embedded at build time from the installed gymnasium).
    pub fn xml(self) -> &'static str {
        match self {
            Locomotion::Hopper => include_str!(concat!(env!("OUT_DIR"), "/hopper.xml")),
            Locomotion::Walker2d => include_str!(concat!(env!("OUT_DIR"), "/walker2d_v5.xml")),
            Locomotion::HalfCheetah => include_str!(concat!(env!("OUT_DIR"), "/half_cheetah.xml")),
            Locomotion::Ant => include_str!(concat!(env!("OUT_DIR"), "/ant.xml")),
            Locomotion::Humanoid => include_str!(concat!(env!("OUT_DIR"), "/humanoid.xml")),
        }
    }
}

/// The simulator quantities the tasks read after a step (all of `mjData`'s, body-major).
pub struct Readout<'a> {
    pub qpos: &'a [f64],
    pub qvel: &'a [f64],
    /// `ctrl` as set for this step (Humanoid's control cost reads it, not the action).
    pub ctrl: &'a [f64],
    /// `cfrc_ext`, `[nbody][6]` flattened.
    pub cfrc_ext: &'a [f64],
    /// `cinert`, `[nbody][10]` flattened (Humanoid).
    pub cinert: &'a [f64],
    /// `cvel`, `[nbody][6]` flattened (Humanoid).
    pub cvel: &'a [f64],
    /// `qfrc_actuator` (Humanoid).
    pub qfrc_actuator: &'a [f64],
}

/// The reward of one step, term by term, as gymnasium's `info` reports them (costs positive).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct RewardTerms {
    /// `forward_reward_weight * x_velocity` (`info["reward_forward"]`).
    pub forward: f64,
    /// `healthy_reward` when healthy, else 0 (`info["reward_survive"]`; HalfCheetah: 0).
    pub healthy: f64,
    /// The control cost (`-info["reward_ctrl"]`).
    pub ctrl: f64,
    /// The contact cost (`-info["reward_contact"]`; 0 where the env has none).
    pub contact: f64,
}

impl RewardTerms {
    /// `rewards - costs` as gymnasium forms it.
    pub fn total(&self) -> f64 {
        (self.forward + self.healthy) - (self.ctrl + self.contact)
    }
}

/// `np.sum` of a contiguous float64 array: numpy's pairwise summation (8 accumulators, blocks
/// of 128, a plain loop below 8 elements), so sums agree with gymnasium's to the last bit.
pub fn np_sum(a: &[f64]) -> f64 {
    const BLOCK: usize = 128;
    if a.len() < 8 {
        let mut res = 0.0;
        for &x in a {
            res += x;
        }
        res
    } else if a.len() <= BLOCK {
        let mut r = [0.0f64; 8];
        r.copy_from_slice(&a[..8]);
        let whole = a.len() - a.len() % 8;
        let mut i = 8;
        while i < whole {
            for (k, rk) in r.iter_mut().enumerate() {
                *rk += a[i + k];
            }
            i += 8;
        }
        let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for &x in &a[whole..] {
            res += x;
        }
        res
    } else {
        let half = (a.len() / 2) / 8 * 8;
        np_sum(&a[..half]) + np_sum(&a[half..])
    }
}

/// `np.sum(np.square(a))`.
pub fn sum_sq(a: &[f64], buf: &mut Vec<f64>) -> f64 {
    buf.clear();
    buf.extend(a.iter().map(|x| x * x));
    np_sum(buf)
}

impl TaskDef {
    /// Observation length for a model with `nq`, `nv`, `nbody` (`nu` for Humanoid's actuator
    /// forces, which are `nv - 6` long).
    pub fn obs_dim(&self, task: Locomotion, nq: usize, nv: usize, nbody: usize) -> usize {
        let base = nq - self.skipped_qpos + nv;
        match task {
            Locomotion::Ant => base + (nbody - 1) * 6,
            Locomotion::Humanoid => base + (nbody - 1) * (10 + 6 + 6) + (nv - 6),
            _ => base,
        }
    }

    /// Writes the observation (`_get_obs`) into `out`, which has [`TaskDef::obs_dim`] entries.
    pub fn observe(&self, task: Locomotion, s: &Readout<'_>, out: &mut [f64]) {
        let mut at = 0;
        let mut put = |xs: &mut dyn Iterator<Item = f64>| {
            for x in xs {
                out[at] = x;
                at += 1;
            }
        };
        put(&mut s.qpos[self.skipped_qpos..].iter().copied());
        match self.obs_vel_clip {
            Some(c) => put(&mut s.qvel.iter().map(|v| v.clamp(-c, c))),
            None => put(&mut s.qvel.iter().copied()),
        }
        match task {
            Locomotion::Ant => put(&mut s.cfrc_ext[6..].iter().map(|f| f.clamp(-1.0, 1.0))),
            Locomotion::Humanoid => {
                put(&mut s.cinert[10..].iter().copied());
                put(&mut s.cvel[6..].iter().copied());
                put(&mut s.qfrc_actuator[6..].iter().copied());
                put(&mut s.cfrc_ext[6..].iter().copied());
            }
            _ => {}
        }
    }

    /// Whether the state is healthy (`is_healthy`); HalfCheetah always is.
    pub fn is_healthy(&self, task: Locomotion, qpos: &[f64], qvel: &[f64]) -> bool {
        let open = |lo: f64, x: f64, hi: f64| lo < x && x < hi;
        match task {
            Locomotion::Hopper => {
                // state_vector()[2:] = qpos[2:] ++ qvel, all inside (-100, 100).
                let state_ok = qpos[2..]
                    .iter()
                    .chain(qvel)
                    .all(|&v| open(-100.0, v, 100.0));
                state_ok && open(0.7, qpos[1], f64::INFINITY) && open(-0.2, qpos[2], 0.2)
            }
            Locomotion::Walker2d => open(0.8, qpos[1], 2.0) && open(-1.0, qpos[2], 1.0),
            Locomotion::HalfCheetah => true,
            Locomotion::Ant => {
                // Closed interval here, as gymnasium writes it (`min_z <= z <= max_z`).
                qpos.iter().chain(qvel).all(|v| v.is_finite()) && (0.2..=1.0).contains(&qpos[2])
            }
            Locomotion::Humanoid => open(1.0, qpos[2], 2.0),
        }
    }

    /// Reward terms of a step with forward velocity `x_velocity`, the post-step health, the
    /// action `action` (what the env was given) and the post-step readout.
    pub fn reward(
        &self,
        task: Locomotion,
        x_velocity: f64,
        healthy: bool,
        action: &[f64],
        s: &Readout<'_>,
        buf: &mut Vec<f64>,
    ) -> RewardTerms {
        let forward = self.forward_reward_weight * x_velocity;
        let healthy = if healthy { self.healthy_reward } else { 0.0 };
        // Humanoid's control cost reads data.ctrl; the others the action (the same numbers
        // here, since the env sets ctrl to the action).
        let ctrl_src = if task == Locomotion::Humanoid {
            s.ctrl
        } else {
            action
        };
        let ctrl = self.ctrl_cost_weight * sum_sq(ctrl_src, buf);
        let contact = match task {
            Locomotion::Ant => {
                buf.clear();
                buf.extend(s.cfrc_ext.iter().map(|f| {
                    let c = f.clamp(-1.0, 1.0);
                    c * c
                }));
                self.contact_cost_weight * np_sum(buf)
            }
            // Clipped to (-inf, 10].
            Locomotion::Humanoid => (self.contact_cost_weight * sum_sq(s.cfrc_ext, buf)).min(10.0),
            _ => 0.0,
        };
        RewardTerms {
            forward,
            healthy,
            ctrl,
            contact,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn np_sum_follows_numpys_pairwise_order() {
        // Below 8: left to right.
        let a = [1e16, 1.0, -1e16];
        assert_eq!(np_sum(&a), (1e16 + 1.0) - 1e16);
        // 8 accumulators: element 8 joins element 0 before the tree, so 1.0 survives (a left
        // to right sum loses it).
        let mut b = vec![0.0; 16];
        b[0] = 1e16;
        b[8] = -1e16;
        b[1] = 1.0;
        assert_eq!(np_sum(&b), 1.0);
        // Long arrays split in halves rounded down to a multiple of 8.
        let c: Vec<f64> = (0..300).map(|i| i as f64 * 0.1).collect();
        let want = np_sum(&c[..144]) + np_sum(&c[144..]);
        assert_eq!(np_sum(&c), want);
        assert!((np_sum(&c) - 4485.0).abs() < 1e-9);
    }

    #[test]
    fn ids_round_trip_and_defaults_are_gymnasiums() {
        for t in Locomotion::ALL {
            assert_eq!(Locomotion::from_id(t.id()), Some(t));
        }
        assert_eq!(Locomotion::from_id("Hopper-v4"), None);
        let h = Locomotion::Humanoid.def();
        assert_eq!(
            (h.frame_skip, h.healthy_reward, h.forward_reward_weight),
            (5, 5.0, 1.25)
        );
        let a = Locomotion::Ant.def();
        assert_eq!((a.ctrl_cost_weight, a.contact_cost_weight), (0.5, 5e-4));
        assert_eq!(Locomotion::Walker2d.def().xml_file, "walker2d_v5.xml");
    }

    #[test]
    fn reward_total_is_rewards_minus_costs() {
        let t = RewardTerms {
            forward: 0.3,
            healthy: 1.0,
            ctrl: 0.25,
            contact: 0.05,
        };
        assert_eq!(t.total(), (0.3 + 1.0) - (0.25 + 0.05));
    }
}
