//! The in-process locomotion suites without Python: specs, episode identity, determinism,
//! action mapping, ends, and the errors of bad calls.

mod common;

use common::{obs, step, step_err};

use envs::mujoco::{Locomotion, MujocoConfig, MujocoSuite};
use envs::{EnvError, EpisodeId, Suite, VecEnv};

fn ep(index: u64) -> EpisodeId {
    EpisodeId {
        task: 0,
        index,
        seed: 3,
    }
}

#[test]
fn specs_match_gymnasiums_spaces() {
    let want = [
        ("mujoco:Hopper-v5", 11, 3),
        ("mujoco:Walker2d-v5", 17, 6),
        ("mujoco:HalfCheetah-v5", 17, 6),
        ("mujoco:Ant-v5", 105, 8),
        ("mujoco:Humanoid-v5", 348, 17),
    ];
    let suites = MujocoSuite::all().unwrap();
    for (s, (name, obs_dim, act_dim)) in suites.iter().zip(want) {
        let spec = s.spec();
        assert_eq!(
            (spec.name.as_str(), spec.obs_dim, spec.act_dim),
            (name, obs_dim, act_dim)
        );
        assert_eq!((spec.horizon, spec.success_hold), (1000, 1));
        assert_eq!(spec.tasks.len(), 1);
        assert_eq!(spec.tasks[0].name, &name["mujoco:".len()..]);
    }
}
