//! The real Python worker hosting gymnasium envs: Pendulum-v1 (reward and action scaling
//! checked against the env's published formula), the tests' own point envs (success hold,
//! env terminals, bad observations), bad actions, and worker deaths: kill -9 mid-episode,
//! a hung worker, a worker that dies on every restart, a missing interpreter.

mod common;

use common::{obs, step, step_err};

use envs::bridge::{BridgeConfig, BridgeEnv, BridgeSuite};
use envs::{EnvError, EpisodeId, Suite, VecEnv};

fn cfg() -> BridgeConfig {
    BridgeConfig {
        python: common::python().display().to_string(),
        python_path: vec![common::test_envs_dir()],
        ..BridgeConfig::default()
    }
}

fn point(mode: &str, cfg: BridgeConfig) -> BridgeSuite {
    BridgeSuite::gym(
        &[format!("flowgate_test_envs:FlowgatePoint-{mode}-v0")],
        cfg,
    )
    .unwrap()
}

fn ep(task: usize, index: u64) -> EpisodeId {
    EpisodeId {
        task,
        index,
        seed: 5,
    }
}

#[test]
fn pendulum_reward_and_action_scaling_follow_the_env_formula() {
    let suite = BridgeSuite::gym(&["Pendulum-v1".into()], cfg()).unwrap();
    let spec = suite.spec().clone();
    assert_eq!(spec.name, "gym:Pendulum-v1");
    assert_eq!((spec.obs_dim, spec.act_dim), (3, 1));
    // Pendulum's own time limit is 200 steps; success is never reported, so the hold is 1.
    assert_eq!((spec.horizon, spec.success_hold), (200, 1));
    assert_eq!(spec.tasks[0].instruction, "Pendulum-v1");
    let mut env = suite.make(&[0, 0]).unwrap();
    env.reset(0, ep(0, 0)).unwrap();
    env.reset(1, ep(0, 1)).unwrap();
    let a = [0.5f32, -1.0];
    for t in 0..200 {
        let before = [obs(env.as_ref(), 0), obs(env.as_ref(), 1)];
        let out = step(env.as_mut(), &[0, 1], &a);
        for (j, o) in before.iter().enumerate() {
            // r = -(θ² + 0.1 θ̇² + 0.001 u²), u = 2a on Box(-2, 2), at the state before the step.
            let (c, s, w) = (o[0] as f64, o[1] as f64, o[2] as f64);
            assert!(((c * c + s * s) - 1.0).abs() < 1e-5);
            let theta = s.atan2(c);
            let u = 2.0 * a[j] as f64;
            let r = -(theta * theta + 0.1 * w * w + 0.001 * u * u);
            assert!(
                (out[j].reward - r).abs() < 1e-4 * (1.0 + r.abs()),
                "step {t} slot {j}: reward {} vs formula {r}",
                out[j].reward
            );
            assert!(!out[j].terminated && !out[j].failed && !out[j].env_terminal);
            assert_eq!(out[j].truncated, t == 199, "step {t}");
        }
    }
    let e = env.expert(&[0], &mut [0.0]).unwrap_err().to_string();
    assert!(
        e.contains("no scripted expert") && e.contains("pretrain"),
        "{e}"
    );
}

#[test]
fn same_identity_gives_the_same_episode_in_any_slot_and_env() {
    let suite = point("plain", cfg());
    let mut a = suite.make(&[0]).unwrap();
    let mut b = suite.make(&[0, 0, 0]).unwrap();
    a.reset(0, ep(0, 7)).unwrap();
    b.reset(1, ep(0, 3)).unwrap();
    b.reset(2, ep(0, 7)).unwrap();
    b.reset(0, ep(0, 7)).unwrap();
    assert_eq!(obs(a.as_ref(), 0), obs(b.as_ref(), 2));
    assert_eq!(obs(a.as_ref(), 0), obs(b.as_ref(), 0));
    assert_ne!(obs(a.as_ref(), 0), obs(b.as_ref(), 1));
    // Scaling [-1, 1] onto Box(-2, 2): x moves by 2a; reward is the new x.
    let x0 = obs(a.as_ref(), 0)[0];
    let out = step(a.as_mut(), &[0], &[0.25]);
    assert!((obs(a.as_ref(), 0)[0] - (x0 + 0.5)).abs() < 1e-6);
    assert!((out[0].reward - f64::from(x0 + 0.5)).abs() < 1e-6);
    // Out-of-range actions are clipped to the space.
    let out = step(a.as_mut(), &[0], &[3.0]);
    assert!((out[0].reward - f64::from(x0 + 2.5)).abs() < 1e-5);
}

#[test]
fn success_must_hold_and_env_terminals_are_not_successes() {
    // info["success"] from step 3 on; hold 2 ends the episode at step 4.
    let suite = point(
        "success",
        BridgeConfig {
            success_hold: 2,
            ..cfg()
        },
    );
    let mut env = suite.make(&[0]).unwrap();
    env.reset(0, ep(0, 0)).unwrap();
    for t in 1..=4 {
        let o = step(env.as_mut(), &[0], &[0.0])[0];
        assert_eq!(o.terminated, t == 4, "step {t}");
        assert!(!o.truncated);
    }
    let e = step_err(env.as_mut(), &[0], &[0.0]);
    assert!(matches!(e, EnvError::EpisodeOver { slot: 0, .. }), "{e}");
    // The env's own termination at step 3 (no success): truncated + env_terminal.
    let suite = point("falls", cfg());
    let mut env = suite.make(&[0]).unwrap();
    env.reset(0, ep(0, 0)).unwrap();
    for t in 1..=3 {
        let o = step(env.as_mut(), &[0], &[0.1])[0];
        assert_eq!((o.truncated, o.env_terminal), (t == 3, t == 3), "step {t}");
        assert!(!o.terminated && !o.failed);
    }
}

#[test]
fn bad_actions_are_refused_before_the_worker_sees_them() {
    let suite = point("plain", cfg());
    let mut env = suite.make(&[0, 0]).unwrap();
    env.reset(0, ep(0, 0)).unwrap();
    env.reset(1, ep(0, 1)).unwrap();
    let before = obs(env.as_ref(), 0);
    let e = step_err(env.as_mut(), &[0, 1], &[0.1, f32::NAN]);
    assert!(matches!(e, EnvError::BadAction { slot: 1, .. }), "{e}");
    assert!(e.to_string().contains("NaN"), "{e}");
    let e = step_err(env.as_mut(), &[0, 1], &[0.1]);
    assert!(matches!(
        e,
        EnvError::Shape {
            what: "actions",
            got: 1,
            expected: 2,
            ..
        }
    ));
    let e = step_err(env.as_mut(), &[0, 0], &[0.1, 0.1]);
    assert!(matches!(e, EnvError::DuplicateSlot { slot: 0, .. }), "{e}");
    // Nothing moved: slot 0 is where it was, and steps on.
    assert_eq!(obs(env.as_ref(), 0), before);
    let o = step(env.as_mut(), &[0], &[0.0])[0];
    assert!(!o.done());
    assert_eq!(obs(env.as_ref(), 0)[1], 1.0, "first step of the episode");
}

#[test]
fn bad_observations_are_errors_naming_env_and_slot() {
    for (mode, what) in [("nan", "NaN"), ("shape", "length 3, expected 2")] {
        let suite = point(mode, cfg());
        let mut env = suite.make(&[0, 0]).unwrap();
        env.reset(0, ep(0, 0)).unwrap();
        env.reset(1, ep(0, 1)).unwrap();
        step(env.as_mut(), &[0, 1], &[0.0, 0.0]);
        step(env.as_mut(), &[0, 1], &[0.0, 0.0]);
        let e = step_err(env.as_mut(), &[1], &[0.0]);
        assert!(
            matches!(e, EnvError::BadObservation { slot: 1, .. }),
            "{mode}: {e}"
        );
        let text = e.to_string();
        assert!(
            text.contains(&format!("gym:flowgate_test_envs:FlowgatePoint-{mode}-v0"))
                && text.contains("slot 1")
                && text.contains(what),
            "{text}"
        );
    }
}

#[test]
fn suites_need_one_shape_and_clear_startup_errors() {
    let ids = [
        "flowgate_test_envs:FlowgatePoint-plain-v0".to_string(),
        "flowgate_test_envs:FlowgateWide-v0".to_string(),
    ];
    let e = BridgeSuite::gym(&ids, cfg()).unwrap_err().to_string();
    assert!(
        e.contains("one suite needs one shape") && e.contains("obs 5"),
        "{e}"
    );
    let two = [
        ids[0].clone(),
        "flowgate_test_envs:FlowgatePoint-success-v0".into(),
    ];
    let suite = BridgeSuite::gym(&two, cfg()).unwrap();
    assert_eq!(suite.spec().tasks.len(), 2);
    let e = BridgeSuite::gym(&["NoSuchEnv-v9".into()], cfg())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("NoSuchEnv-v9") && e.contains("did not start"),
        "{e}"
    );
    let e = BridgeSuite::gym(
        &["Pendulum-v1".into()],
        BridgeConfig {
            python: "/nonexistent/bin/python".into(),
            ..cfg()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("/nonexistent/bin/python"), "{e}");
}

fn pids(env: &BridgeEnv) -> Vec<u32> {
    env.worker_pids().into_iter().map(|p| p.unwrap()).collect()
}

#[test]
fn killed_worker_fails_its_episodes_restarts_and_the_env_goes_on() {
    let suite = point(
        "plain",
        BridgeConfig {
            workers: 2,
            ..cfg()
        },
    );
    // Slots 0, 2 on worker 0; 1, 3 on worker 1.
    let mut env = suite.make_env(&[0, 0, 0, 0]).unwrap();
    for s in 0..4 {
        env.reset(s, ep(0, s as u64)).unwrap();
    }
    step(&mut env, &[0, 1, 2, 3], &[0.1; 4]);
    let before = pids(&env);
    common::signal(before[0], "KILL");
    // Slot 2 sits this step out: its episode is lost all the same, and ends at its next step.
    let out = step(&mut env, &[0, 1, 3], &[0.1; 3]);
    assert!(
        out[0].truncated && out[0].failed && !out[0].terminated,
        "{:?}",
        out[0]
    );
    assert!(!out[1].done() && !out[2].done());
    let inc = env.incidents();
    assert_eq!(inc.len(), 1);
    assert_eq!((inc[0].worker, inc[0].op), (0, "step"));
    assert!(inc[0].status.contains("signal: 9"), "{}", inc[0].status);
    assert_eq!(
        inc[0].failed_episodes,
        vec![(0, ep(0, 0)), (2, ep(0, 2))],
        "both of worker 0's episodes failed"
    );
    let after = pids(&env);
    assert_ne!(after[0], before[0]);
    assert_eq!(after[1], before[1]);
    let o = step(&mut env, &[2], &[0.1])[0];
    assert!(o.truncated && o.failed);
    // The restarted worker serves new episodes like the first one did.
    let mut fresh = suite.make(&[0]).unwrap();
    fresh.reset(0, ep(0, 9)).unwrap();
    env.reset(0, ep(0, 9)).unwrap();
    env.reset(2, ep(0, 10)).unwrap();
    assert_eq!(obs(&env, 0), obs(fresh.as_ref(), 0));
    let a = step(&mut env, &[0, 2, 1], &[0.3, 0.3, 0.3]);
    let b = step(fresh.as_mut(), &[0], &[0.3]);
    assert_eq!(a[0], b[0]);
    assert_eq!(obs(&env, 0), obs(fresh.as_ref(), 0));
    assert!(!a[1].failed && !a[2].failed);
}

#[test]
fn hung_worker_is_killed_after_the_step_timeout() {
    let suite = point(
        "plain",
        BridgeConfig {
            workers: 1,
            step_timeout_s: 1.0,
            ..cfg()
        },
    );
    let mut env = suite.make_env(&[0]).unwrap();
    env.reset(0, ep(0, 0)).unwrap();
    let pid = pids(&env)[0];
    common::signal(pid, "STOP");
    let t = std::time::Instant::now();
    let o = step(&mut env, &[0], &[0.0])[0];
    assert!(o.failed && o.truncated);
    assert!(t.elapsed().as_secs_f64() >= 1.0);
    let inc = &env.incidents()[0];
    assert!(inc.cause.contains("no reply within 1.0 s"), "{}", inc.cause);
    assert_ne!(pids(&env)[0], pid);
    env.reset(0, ep(0, 1)).unwrap();
    assert!(!step(&mut env, &[0], &[0.0])[0].done());
}

#[test]
fn worker_dying_on_every_restart_fails_after_the_bounded_restarts() {
    let dir = tempfile::tempdir().unwrap();
    let count = dir.path().join("starts");
    let wrapper = dir.path().join("python");
    // First start runs the real interpreter; every later one dies at once with a message.
    std::fs::write(
        &wrapper,
        format!(
            "#!/bin/sh\nn=$(cat '{c}' 2>/dev/null || echo 0)\necho $((n+1)) > '{c}'\n\
             if [ \"$n\" = 0 ]; then exec '{py}' \"$@\"; fi\n\
             echo \"simulated crash on start $n\" >&2\nexit 3\n",
            c = count.display(),
            py = common::python().display()
        ),
    )
    .unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&wrapper, std::fs::Permissions::from_mode(0o755)).unwrap();
    let suite = BridgeSuite::gym(
        &["Pendulum-v1".into()],
        BridgeConfig {
            python: common::python().display().to_string(),
            ..BridgeConfig::default()
        },
    )
    .unwrap();
    // Same spec, served through the wrapper.
    let launcher = envs::bridge::python_launcher(&wrapper).unwrap();
    let suite = BridgeSuite::new(
        suite.def().clone(),
        BridgeConfig {
            max_restarts: 2,
            workers: 1,
            ..BridgeConfig::default()
        },
        std::sync::Arc::new(launcher),
    )
    .unwrap();
    let mut env = suite.make_env(&[0]).unwrap();
    env.reset(0, ep(0, 0)).unwrap();
    common::signal(pids(&env)[0], "KILL");
    let e = step_err(&mut env, &[0], &[0.0]);
    assert!(
        matches!(e, EnvError::WorkerGaveUp { restarts: 2, .. }),
        "{e}"
    );
    let text = e.to_string();
    assert!(
        text.contains("2 restarts without a healthy stretch")
            && text.contains("simulated crash on start 2"),
        "{text}"
    );
    assert_eq!(std::fs::read_to_string(&count).unwrap().trim(), "3");
    // Each failed attempt is logged as an incident.
    assert_eq!(env.incidents().len(), 2);
    assert_eq!(env.incidents()[0].failed_episodes, vec![(0, ep(0, 0))]);
}
