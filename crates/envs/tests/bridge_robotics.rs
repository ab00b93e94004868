//! Franka Kitchen (gymnasium-robotics) and robomimic's Can (robosuite) through the real worker:
//! the fixed specs, D4RL's kitchen observation layout, episodes as pure functions of their
//! identity (the same identity in another slot gives the same bits, also after replaying the
//! same actions), sparse rewards under random actions, and Can's optional camera frames
//! (robomimic's 84×84 `agentview` and `robot0_eye_in_hand`, rendered through EGL); the
//! scripted experts: Can's puts the can in its bin, Kitchen's completes a subtask, both
//! deterministic (two slots on the same identity get the same expert actions at every step),
//! and an expert request on kitchen subtasks without an expert is an error naming them.
//!
//! Needs `.venv-robotics` (scripts/setup-robotics.sh) or `FLOWGATE_ROBOTICS_PYTHON`; fails,
//! never skips, when it is missing.

mod common;

use std::path::PathBuf;

use common::{obs, step};

use std::sync::Arc;

use envs::bridge::robotics::{self, RobomimicConfig, CAN_SUITE, KITCHEN, ROBOMIMIC_CAMERAS};
use envs::bridge::{python_launcher, BridgeConfig, BridgeSuite};
use envs::{CameraSpec, EpisodeId, StepOut, Suite, VecEnv};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn python() -> String {
    let p = std::env::var_os("FLOWGATE_ROBOTICS_PYTHON")
        .filter(|p| !p.is_empty())
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../.venv-robotics/bin/python")
        });
    assert!(
        p.exists(),
        "the Kitchen/Can bridge tests need the robotics venv's Python at {} (run \
         scripts/setup-robotics.sh or set FLOWGATE_ROBOTICS_PYTHON)",
        p.display()
    );
    p.display().to_string()
}

fn cfg() -> BridgeConfig {
    BridgeConfig {
        python: python(),
        workers: 1,
        start_timeout_s: 600.0,
        step_timeout_s: 120.0,
        ..BridgeConfig::default()
    }
}

fn ep(index: u64) -> EpisodeId {
    EpisodeId {
        task: 0,
        index,
        seed: 2,
    }
}

#[test]
fn specs_are_fixed_and_need_no_process() {
    let none = BridgeConfig {
        python: "/nonexistent/python".into(),
        ..BridgeConfig::default()
    };
    for (name, _, _) in KITCHEN {
        let s = BridgeSuite::kitchen(name, none.clone()).unwrap().unwrap();
        let spec = s.spec();
        assert_eq!(spec.name, name);
        assert_eq!(
            (spec.obs_dim, spec.act_dim, spec.horizon, spec.success_hold),
            (60, 9, 280, 1)
        );
        assert_eq!(spec.tasks.len(), 1);
    }
    assert!(BridgeSuite::kitchen("kitchen-bogus", none.clone()).is_none());
    let s = BridgeSuite::robomimic_can(none.clone()).unwrap();
    let spec = s.spec();
    assert_eq!(spec.name, CAN_SUITE);
    assert_eq!(
        (spec.obs_dim, spec.act_dim, spec.horizon, spec.success_hold),
        (23, 7, 300, 1)
    );
    // State only by default; robomimic's image observation on request, the state unchanged.
    assert!(spec.cameras.is_empty());
    let s = BridgeSuite::robomimic_can_with(none.clone(), &RobomimicConfig::images()).unwrap();
    let cam = |name: &str| CameraSpec {
        name: name.into(),
        height: 84,
        width: 84,
    };
    assert_eq!(
        s.spec().cameras,
        [cam("agentview"), cam("robot0_eye_in_hand")]
    );
    assert_eq!(s.spec().image_bytes(), 2 * 84 * 84 * 3);
    assert_eq!(s.spec().obs_dim, 23);
    let refused = |r: RobomimicConfig| {
        BridgeSuite::robomimic_can_with(none.clone(), &r)
            .unwrap_err()
            .to_string()
    };
    let e = refused(RobomimicConfig {
        cameras: vec!["agent view".into()],
        ..RobomimicConfig::default()
    });
    assert!(e.contains("suite.robomimic.cameras"), "{e}");
    let e = refused(RobomimicConfig {
        cameras: vec!["agentview".into(), "agentview".into()],
        ..RobomimicConfig::default()
    });
    assert!(e.contains("listed twice"), "{e}");
    let e = refused(RobomimicConfig {
        image_size: [84, 4],
        ..RobomimicConfig::images()
    });
    assert!(e.contains("suite.robomimic.image_size"), "{e}");
}

/// Resets slots 0 and 1 to the same identity and slot 2 to another, steps all three with
/// random actions (slot 1 and 0 with the same), and checks the identity properties.
fn identity_and_replay(suite: &BridgeSuite, steps: usize) -> Vec<Vec<f32>> {
    let d = suite.spec().act_dim;
    let mut env = suite.make(&[0, 0, 0]).unwrap();
    env.reset(0, ep(5)).unwrap();
    env.reset(1, ep(5)).unwrap();
    env.reset(2, ep(6)).unwrap();
    let first = obs(env.as_ref(), 0);
    assert_eq!(first, obs(env.as_ref(), 1));
    assert_ne!(first, obs(env.as_ref(), 2));
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut seen = vec![first];
    for t in 0..steps {
        let a: Vec<f32> = (0..d).map(|_| rng.random_range(-1.0..1.0)).collect();
        let b: Vec<f32> = (0..d).map(|_| rng.random_range(-1.0..1.0)).collect();
        let all: Vec<f32> = a.iter().chain(&a).chain(&b).copied().collect();
        let out = step(env.as_mut(), &[0, 1, 2], &all);
        assert_eq!(out[0], out[1], "step {t}");
        assert!(
            out.iter().all(|o| !o.done() && o.reward == 0.0),
            "step {t}: {out:?}"
        );
        let o = obs(env.as_ref(), 0);
        assert_eq!(o, obs(env.as_ref(), 1), "step {t}");
        seen.push(o);
    }
    // A new reset to the same identity starts the same episode again.
    env.reset(2, ep(5)).unwrap();
    assert_eq!(obs(env.as_ref(), 2), seen[0]);
    seen
}

#[test]
fn kitchen_complete_has_d4rls_observation_and_pure_episodes() {
    let suite = BridgeSuite::kitchen("kitchen-complete", cfg())
        .unwrap()
        .unwrap();
    let seen = identity_and_replay(&suite, 5);
    // The goal block (entries 30..60): microwave -0.75 at qpos 22, the light switch at 17-18,
    // the slide cabinet at 19, the kettle at 23-29; everything else 0.
    let goal = &seen[0][30..];
    let mut want = [0.0f32; 30];
    want[17] = -0.69;
    want[18] = -0.05;
    want[19] = 0.37;
    want[22] = -0.75;
    want[23..30].copy_from_slice(&[-0.23, 0.75, 1.62, 0.99, 0.0, 0.0, -0.06]);
    assert_eq!(goal, want);
    // The robot starts near its rest pose; the state moves under random actions.
    assert_ne!(seen[0][..9], seen[5][..9]);
}

#[test]
fn kitchen_mixed_has_the_bottom_burner_instead_of_the_slide_cabinet() {
    let suite = BridgeSuite::kitchen("kitchen-mixed", cfg())
        .unwrap()
        .unwrap();
    let mut env = suite.make(&[0]).unwrap();
    env.reset(0, ep(0)).unwrap();
    let o = obs(env.as_ref(), 0);
    assert_eq!((o[30 + 11], o[30 + 12]), (-0.88, -0.01));
    assert_eq!(o[30 + 19], 0.0);
}

#[test]
fn can_has_robomimics_state_and_pure_episodes() {
    let suite = BridgeSuite::robomimic_can(cfg()).unwrap();
    let seen = identity_and_replay(&suite, 5);
    // Quaternions are unit length: the end effector's (3..7), the can's (12..16) and the
    // can's relative to the end effector (19..23), filled in from the first observation on.
    for q in [&seen[0][3..7], &seen[0][12..16], &seen[0][19..23]] {
        let n: f32 = q.iter().map(|x| x * x).sum();
        assert!((n - 1.0).abs() < 1e-4, "{q:?}");
    }
    // The relative position is in the gripper's frame: as long as the can-to-gripper distance.
    let norm = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>().sqrt();
    let world: Vec<f32> = (0..3).map(|k| seen[0][9 + k] - seen[0][k]).collect();
    assert!(
        (norm(&seen[0][16..19]) - norm(&world)).abs() < 1e-3,
        "{:?}",
        &seen[0]
    );
}

fn frames(env: &dyn VecEnv, slot: usize, bytes: usize) -> Vec<u8> {
    let mut f = vec![0u8; bytes];
    env.observe_images(slot, &mut f).unwrap();
    f
}

/// Distinct RGB colours in one HWC frame.
fn colours(frame: &[u8]) -> usize {
    let mut c: Vec<&[u8]> = frame.chunks_exact(3).collect();
    c.sort_unstable();
    c.dedup();
    c.len()
}

#[test]
fn can_with_cameras_gives_robomimics_frames_as_a_function_of_the_seed() {
    let suite = BridgeSuite::robomimic_can_with(cfg(), &RobomimicConfig::images()).unwrap();
    let spec = suite.spec().clone();
    let bytes = spec.image_bytes();
    // One slot, three resets: identity 5, identity 6, identity 5 again (soft resets: no new
    // env, so this costs one env build with its renderer).
    let mut env = suite.make(&[0]).unwrap();
    env.reset(0, ep(5)).unwrap();
    let (state, first) = (obs(env.as_ref(), 0), frames(env.as_ref(), 0, bytes));
    env.reset(0, ep(6)).unwrap();
    let (other_state, other) = (obs(env.as_ref(), 0), frames(env.as_ref(), 0, bytes));
    env.reset(0, ep(5)).unwrap();
    assert_eq!(obs(env.as_ref(), 0), state);
    assert!(
        frames(env.as_ref(), 0, bytes) == first,
        "the same seed rendered different frames"
    );
    for (c, cam) in spec.cameras.iter().enumerate() {
        let r = spec.camera_range(c);
        let n = colours(&first[r.clone()]);
        assert!(n > 100, "{}: only {n} colours", cam.name);
        assert_eq!(cam.name, ROBOMIMIC_CAMERAS[c]);
    }
    // Another placement of the can: the fixed agentview camera sees it elsewhere. Upright
    // (robomimic's orientation), a can farther from the robot (larger x) is lower in the frame;
    // in robosuite's raw OpenGL frames it would be higher.
    let r = spec.camera_range(0);
    assert_ne!(first[r.clone()], other[r.clone()]);
    let (row_a, row_b) = (red_row(&first[r.clone()], 84), red_row(&other[r], 84));
    let (xa, xb) = (state[9], other_state[9]);
    eprintln!("can x {xa} -> {xb}, its mean row {row_a} -> {row_b}");
    assert!(
        (xb - xa).abs() > 0.05,
        "identities 5 and 6 no longer place the can far apart ({xa}, {xb}): pick others"
    );
    assert_eq!(
        (row_b - row_a).signum(),
        (xb - xa).signum(),
        "the can moved from x {xa} to {xb}, its image from row {row_a} to {row_b}: not upright"
    );
}

/// Mean row of the can's red pixels in an upright `width`-wide HWC frame.
fn red_row(frame: &[u8], width: usize) -> f32 {
    let rows: Vec<usize> = frame
        .chunks_exact(3)
        .enumerate()
        .filter(|(_, p)| p[0] > 150 && p[1] < 80 && p[2] < 80)
        .map(|(i, _)| i / width)
        .collect();
    assert!(
        rows.len() >= 3,
        "the can is not in view ({} red pixels)",
        rows.len()
    );
    rows.iter().sum::<usize>() as f32 / rows.len() as f32
}

/// Runs the expert on slots 0 and 1, both reset to `id`, in lockstep until the episode ends
/// or `until(step outcome, observation)` holds; asserts the two slots get the same expert
/// actions and observations at every step. Returns the last outcome, observation and steps.
fn expert_twice(
    suite: &BridgeSuite,
    id: EpisodeId,
    max_steps: usize,
    until: impl Fn(&StepOut, &[f32]) -> bool,
) -> (StepOut, Vec<f32>, usize) {
    let ad = suite.spec().act_dim;
    let mut env = suite.make(&[0, 0]).unwrap();
    env.reset(0, id).unwrap();
    env.reset(1, id).unwrap();
    let mut a = vec![0f32; 2 * ad];
    for t in 1..=max_steps {
        env.expert(&[0, 1], &mut a).unwrap();
        assert_eq!(a[..ad], a[ad..], "step {t}: expert actions differ");
        assert!(a.iter().all(|v| (-1.0..=1.0).contains(v)), "{a:?}");
        let out = step(env.as_mut(), &[0, 1], &a);
        assert_eq!(out[0], out[1], "step {t}");
        let o = obs(env.as_ref(), 0);
        assert_eq!(o, obs(env.as_ref(), 1), "step {t}");
        if out[0].done() || until(&out[0], &o) {
            return (out[0], o, t);
        }
    }
    panic!("the expert episode did not end in {max_steps} steps");
}

#[test]
fn can_expert_puts_the_can_in_its_bin_deterministically() {
    let suite = BridgeSuite::robomimic_can(cfg()).unwrap();
    let (out, o, steps) = expert_twice(&suite, ep(3), 300, |_, _| false);
    assert!(
        out.terminated && out.reward == 1.0 && !out.failed,
        "{out:?} after {steps} steps"
    );
    // The can (9..12) is in the target bin (robosuite's bin2 at x 0.1, y 0.28; the can's
    // quadrant is x 0.1..0.295, y 0.28..0.525), standing on its floor (z 0.8).
    let (x, y, z) = (o[9], o[10], o[11]);
    assert!(
        (0.1..0.295).contains(&x) && (0.28..0.525).contains(&y) && (0.8..0.9).contains(&z),
        "the can is at {:?}",
        &o[9..12]
    );
    assert!(steps < 250, "{steps} steps");
}

#[test]
fn kitchen_expert_completes_the_kettle_deterministically() {
    let suite = BridgeSuite::kitchen("kitchen-mixed", cfg())
        .unwrap()
        .unwrap();
    // The expert does the kettle first: the first subtask reward is the kettle's, the kettle
    // (qpos 23..26) within the env's 0.3 of its goal block entries.
    let (out, o, steps) = expert_twice(&suite, ep(0), 120, |out, _| out.reward > 0.0);
    assert_eq!(out.reward, 1.0, "{out:?} after {steps} steps");
    let d: f32 = (23..30).map(|i| (o[i] - o[30 + i]).powi(2)).sum();
    assert!(
        d.sqrt() < 0.3,
        "kettle {:?}, goal {:?}",
        &o[23..30],
        &o[53..60]
    );
    // The microwave door (qpos 22) is still shut.
    assert!(o[22].abs() < 0.05, "microwave at {}", o[22]);
}

#[test]
fn an_expert_request_on_kitchen_subtasks_without_one_names_them() {
    let cfg = cfg();
    let mut def = robotics::kitchen_def("kitchen-complete", &cfg).unwrap();
    def.worker_tasks = vec!["microwave,top burner".into()];
    let launcher = python_launcher(std::path::Path::new(&cfg.python)).unwrap();
    let suite = BridgeSuite::new(def, cfg, Arc::new(launcher)).unwrap();
    let mut env = suite.make(&[0]).unwrap();
    env.reset(0, ep(0)).unwrap();
    let mut a = [0f32; 9];
    let e = env.expert(&[0], &mut a).unwrap_err().to_string();
    assert!(
        e.contains("no scripted expert") && e.contains("top burner"),
        "{e}"
    );
}
