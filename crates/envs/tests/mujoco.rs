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

fn hopper() -> MujocoSuite {
    MujocoSuite::new(Locomotion::Hopper, &MujocoConfig::default()).unwrap()
}

#[test]
fn an_episode_is_a_pure_function_of_its_identity() {
    let suite = hopper();
    let mut a = suite.make_env(&[0]).unwrap();
    let mut b = suite.make_env(&[0, 0, 0]).unwrap();
    a.reset(0, ep(4)).unwrap();
    b.reset(1, ep(9)).unwrap();
    b.reset(2, ep(4)).unwrap();
    assert_eq!(a.observe_f64(0).unwrap(), b.observe_f64(2).unwrap());
    assert_ne!(a.observe_f64(0).unwrap(), b.observe_f64(1).unwrap());
    // Stepping other slots in between, in another order, changes nothing.
    for t in 0..30 {
        let x = ((t as f32) * 0.37).sin();
        let oa = step(&mut a, &[0], &[x, -x, 0.5]);
        let ob = step(&mut b, &[1, 2], &[0.1, 0.2, 0.3, x, -x, 0.5]);
        assert_eq!(oa[0], ob[1], "step {t}");
        assert_eq!(a.observe_f64(0).unwrap(), b.observe_f64(2).unwrap());
        if oa[0].done() {
            break;
        }
    }
    // A reset clears everything of the episode before: the same identity starts the same.
    a.reset(0, ep(4)).unwrap();
    let mut fresh = suite.make_env(&[0]).unwrap();
    fresh.reset(0, ep(4)).unwrap();
    assert_eq!(a.state(0).unwrap(), fresh.state(0).unwrap());
}

#[test]
fn reset_noise_has_gymnasiums_scale() {
    // Hopper: qpos0 + U(-5e-3, 5e-3) and qvel U(-5e-3, 5e-3); qpos0 = (0, 1.25, 0, 0, 0, 0).
    let suite = hopper();
    let mut env = suite.make_env(&[0]).unwrap();
    let qpos0 = [0.0, 1.25, 0.0, 0.0, 0.0, 0.0];
    let mut spread = 0.0f64;
    for i in 0..50 {
        env.reset(0, ep(i)).unwrap();
        let (q, v) = env.state(0).unwrap();
        for (x, x0) in q.iter().zip(qpos0) {
            assert!((x - x0).abs() < 5e-3);
            spread = spread.max((x - x0).abs());
        }
        assert!(v.iter().all(|v| v.abs() < 5e-3));
    }
    assert!(spread > 4e-3, "noise spans the range: {spread}");
    // The observation leaves out the root x and clips nothing at rest.
    let (q, v) = env.state(0).unwrap();
    let o = env.observe_f64(0).unwrap();
    assert_eq!(&o[..5], &q[1..]);
    assert_eq!(&o[5..], v);
}

#[test]
fn hopper_reward_is_forward_velocity_plus_health_minus_control() {
    let suite = hopper();
    let mut env = suite.make_env(&[0]).unwrap();
    env.reset(0, ep(0)).unwrap();
    let x0 = env.state(0).unwrap().0[0];
    let a = [0.5f32, -0.25, 1.0];
    let o = step(&mut env, &[0], &a)[0];
    let x1 = env.state(0).unwrap().0[0];
    let ctrl = 1e-3 * (0.25 + 0.0625 + 1.0);
    let want = ((x1 - x0) / 0.008 + 1.0) - ctrl;
    assert!((o.reward - want).abs() < 1e-12, "{} vs {want}", o.reward);
    let t = env.terms(0).unwrap();
    assert_eq!((t.healthy, t.contact), (1.0, 0.0));
    assert!((t.ctrl - ctrl).abs() < 1e-15);
    assert!(!o.done());
}

#[test]
fn actions_map_onto_ctrlrange_after_clipping() {
    let suite = MujocoSuite::new(Locomotion::Humanoid, &MujocoConfig::default()).unwrap();
    let mut env = suite.make_env(&[0]).unwrap();
    env.reset(0, ep(0)).unwrap();
    let mut a = vec![0.0f32; 17];
    a[0] = 1.0;
    a[1] = -0.5;
    a[2] = 7.0;
    a[3] = -3.0;
    step(&mut env, &[0], &a);
    let c = env.ctrl(0).unwrap();
    // Humanoid's ctrlrange is ±0.4: c = -0.4 + (a + 1) · 0.4, a clipped to [-1, 1] first.
    assert!((c[0] - 0.4).abs() < 1e-15 && (c[1] + 0.2).abs() < 1e-15);
    assert!((c[2] - 0.4).abs() < 1e-15 && (c[3] + 0.4).abs() < 1e-15);
    assert!(c[4..].iter().all(|x| x.abs() < 1e-15));
    // Hopper's range is [-1, 1]: the action as it is, clipped.
    let suite = hopper();
    let mut env = suite.make_env(&[0]).unwrap();
    env.reset(0, ep(0)).unwrap();
    step(&mut env, &[0], &[0.3, 2.0, -9.0]);
    assert_eq!(env.ctrl(0).unwrap(), &[0.30000001192092896, 1.0, -1.0]);
}

#[test]
fn a_fall_is_a_terminal_truncation_and_the_horizon_a_plain_one() {
    let suite = hopper();
    let mut env = suite.make_env(&[0]).unwrap();
    env.reset(0, ep(1)).unwrap();
    // Full thrust on every joint topples the hopper within a few dozen steps.
    let mut fell = None;
    for t in 1..=200 {
        let o = step(&mut env, &[0], &[1.0, 1.0, 1.0])[0];
        if o.done() {
            assert!(o.truncated && o.env_terminal && !o.terminated && !o.failed);
            assert_eq!(env.terms(0).unwrap().healthy, 0.0);
            fell = Some(t);
            break;
        }
    }
    assert!(fell.is_some(), "the hopper did not fall");
    let e = step_err(&mut env, &[0], &[0.0; 3]);
    assert!(matches!(e, EnvError::EpisodeOver { slot: 0, .. }), "{e}");
    // HalfCheetah never falls: a short horizon ends it as a plain truncation.
    let cfg = MujocoConfig { horizon: 5 };
    let suite = MujocoSuite::new(Locomotion::HalfCheetah, &cfg).unwrap();
    assert_eq!(suite.spec().horizon, 5);
    let mut env = suite.make_env(&[0]).unwrap();
    env.reset(0, ep(0)).unwrap();
    for t in 1..=5 {
        let o = step(&mut env, &[0], &[1.0, -1.0, 1.0, -1.0, 1.0, -1.0])[0];
        assert_eq!((o.truncated, o.env_terminal), (t == 5, false), "step {t}");
    }
}

#[test]
fn bad_calls_are_refused_naming_the_env_and_slot() {
    let suite = hopper();
    assert!(matches!(
        suite.make(&[0, 1]).err().unwrap(),
        EnvError::NoSuchTask { task: 1, .. }
    ));
    let mut env = suite.make(&[0, 0]).unwrap();
    let e = step_err(env.as_mut(), &[0], &[0.0; 3]);
    assert!(matches!(e, EnvError::NotReset { slot: 0, .. }), "{e}");
    assert!(e.to_string().starts_with("mujoco:Hopper-v5: slot 0"), "{e}");
    let e = env
        .reset(
            0,
            EpisodeId {
                task: 2,
                index: 0,
                seed: 0,
            },
        )
        .unwrap_err();
    assert!(matches!(e, EnvError::WrongTask { asked: 2, .. }), "{e}");
    assert!(matches!(
        env.reset(5, ep(0)).unwrap_err(),
        EnvError::SlotOutOfRange {
            slot: 5,
            slots: 2,
            ..
        }
    ));
    env.reset(0, ep(0)).unwrap();
    env.reset(1, ep(1)).unwrap();
    let before = obs(env.as_ref(), 0);
    let e = step_err(env.as_mut(), &[0, 1], &[0.0, 0.0, 0.0, 0.0, f32::NAN, 0.0]);
    assert!(matches!(e, EnvError::BadAction { slot: 1, .. }), "{e}");
    // A refused call leaves every slot as it was.
    assert_eq!(obs(env.as_ref(), 0), before);
    let e = step_err(env.as_mut(), &[0], &[0.0; 2]);
    assert!(
        matches!(
            e,
            EnvError::Shape {
                what: "actions",
                ..
            }
        ),
        "{e}"
    );
    let e = step_err(env.as_mut(), &[1, 1], &[0.0; 6]);
    assert!(matches!(e, EnvError::DuplicateSlot { slot: 1, .. }), "{e}");
    let e = env.expert(&[0], &mut [0.0; 3]).unwrap_err();
    assert!(matches!(e, EnvError::NoExpert { .. }), "{e}");
    let mut short = vec![0.0; 4];
    assert!(env.observe(0, &mut short).is_err());
}

#[test]
fn suites_are_found_by_name() {
    let cfg = MujocoConfig::default();
    let s = MujocoSuite::by_name("mujoco:Walker2d-v5", &cfg)
        .unwrap()
        .unwrap();
    assert_eq!(s.task(), Locomotion::Walker2d);
    assert!(MujocoSuite::by_name("mujoco:Walker2d-v4", &cfg).is_none());
    assert!(MujocoSuite::by_name("Walker2d-v5", &cfg).is_none());
}
