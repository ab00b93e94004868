//! LIBERO-10 through the real worker (`.venv-libero`, `scripts/setup-libero.sh`): the spec
//! without a process, fixed initial states by episode identity (twice the same, wrapping past
//! 50) with one 64×64 camera, scripted experts satisfying the goal so the success predicate
//! fires and holds (one episode each of the basket, book-caddy and mug-microwave experts), a
//! worker killed mid-episode recovered as for any bridge suite, and the book-caddy state whose
//! solver divergence MuJoCo papers over ending as a terminal non-success. Kept to a few envs (each takes seconds
//! to build) so the file runs in about a minute and a half.

mod common;

use common::{obs, step};

use envs::bridge::libero::{LiberoConfig, LIBERO_10};
use envs::bridge::{BridgeConfig, BridgeEnv, BridgeSuite};
use envs::{EpisodeId, StepOut, Suite, VecEnv};

/// LIBERO-10 task 7 (two objects into the basket), the one most tests use.
const SOUP_CHEESE: usize = 7;
/// LIBERO-10 tasks 5 and 9, whose experts each get one episode.
const BOOK_CADDY: usize = 5;
const MUG_MICROWAVE: usize = 9;

fn suite(tasks: Vec<usize>, cameras: &[&str], workers: usize) -> BridgeSuite {
    BridgeSuite::libero(
        "libero-10",
        BridgeConfig {
            python: common::libero_python().display().to_string(),
            workers,
            ..BridgeConfig::default()
        },
        &LiberoConfig {
            tasks,
            cameras: cameras.iter().map(|c| c.to_string()).collect(),
            image_size: [64, 64],
            ..LiberoConfig::default()
        },
    )
    .unwrap()
}

fn ep(index: u64) -> EpisodeId {
    EpisodeId {
        task: 0,
        index,
        seed: 5,
    }
}

fn frames(env: &dyn VecEnv, slot: usize) -> Vec<u8> {
    let mut f = vec![0u8; env.spec().image_bytes()];
    env.observe_images(slot, &mut f).unwrap();
    f
}

#[test]
fn spec_is_the_paper_pool_and_no_process_is_needed_for_it() {
    let s = BridgeSuite::libero(
        "libero-10",
        BridgeConfig {
            python: "/nonexistent/python".into(),
            ..BridgeConfig::default()
        },
        &LiberoConfig::default(),
    )
    .unwrap();
    let spec = s.spec();
    assert_eq!(
        (spec.obs_dim, spec.act_dim, spec.horizon, spec.success_hold),
        (40, 7, 480, 10)
    );
    let want: Vec<&str> = [1, 2, 3, 5, 6, 7, 9]
        .iter()
        .map(|&i| LIBERO_10[i].2)
        .collect();
    let got: Vec<&str> = spec.tasks.iter().map(|t| t.instruction.as_str()).collect();
    assert_eq!(got, want);
    assert_eq!(spec.cameras.len(), 2);
    // The worker is what fails without LIBERO, naming the fix.
    let e = s.make_env(&[0]).unwrap_err().to_string();
    assert!(e.contains("/nonexistent/python"), "{e}");
}

#[test]
fn a_fixed_initial_state_gives_the_same_observation_and_frames_and_wraps_past_50() {
    let s = suite(vec![SOUP_CHEESE], &["agentview"], 1);
    assert_eq!(s.spec().image_bytes(), 64 * 64 * 3);
    let mut env = s.make(&[0]).unwrap();
    let acts: Vec<f32> = (0..5)
        .flat_map(|k| [0.3, -0.2, 0.1 * k as f32, 0.0, 0.0, 0.05, -1.0])
        .collect();
    let run = |env: &mut Box<dyn VecEnv>, index: u64| {
        env.reset(0, ep(index)).unwrap();
        let start = (obs(env.as_ref(), 0), frames(env.as_ref(), 0));
        for a in acts.chunks(7) {
            assert!(!step(env.as_mut(), &[0], a)[0].done());
        }
        (start, obs(env.as_ref(), 0), frames(env.as_ref(), 0))
    };
    let first = run(&mut env, 3);
    let other = run(&mut env, 4);
    let again = run(&mut env, 3);
    let wrapped = run(&mut env, 53);
    assert_eq!(
        again, first,
        "the same initial state, the same trajectory, the same frames"
    );
    assert_eq!(
        wrapped, first,
        "episode 53 starts from initial state 53 mod 50 = 3"
    );
    assert_ne!(
        other.0 .0, first.0 .0,
        "another episode, another initial state"
    );
    // The observation: the 8-D LeRobot state, then the objects of interest.
    let o = &first.0 .0;
    assert!(o.iter().all(|v| v.is_finite()));
    assert!((0.3..1.5).contains(&o[2]), "end effector height {}", o[2]);
    assert!(
        o[6] > 0.0 && o[7] < 0.0,
        "open gripper fingers {:?}",
        &o[6..8]
    );
    // A picture, not a blank: many distinct colours.
    let px: std::collections::BTreeSet<&[u8]> = first.0 .1.chunks(3).collect();
    assert!(px.len() > 50, "{} distinct colours", px.len());
}

/// One expert episode of LIBERO-10 task `task` (state only, episode 0): the final step and the
/// steps it took.
fn expert_episode(task: usize) -> (StepOut, usize) {
    let s = suite(vec![task], &[], 1);
    let mut env = s.make(&[0]).unwrap();
    env.reset(0, ep(0)).unwrap();
    let mut a = [0.0f32; 7];
    let mut out = [StepOut::default()];
    let mut steps = 0;
    while !out[0].done() {
        env.expert(&[0], &mut a).unwrap();
        env.step(&[0], &a, &mut out).unwrap();
        steps += 1;
    }
    (out[0], steps)
}

fn assert_success((out, steps): (StepOut, usize), within: usize) {
    assert!(
        out.terminated && out.reward == 1.0 && !out.failed,
        "{out:?} after {steps} steps"
    );
    assert!(steps < within, "{steps} steps");
}

#[test]
fn the_expert_satisfies_the_goal_and_the_success_predicate_fires_and_holds() {
    assert_success(expert_episode(SOUP_CHEESE), 400);
}

#[test]
fn the_book_caddy_expert_leans_the_book_into_the_back_compartment() {
    assert_success(expert_episode(BOOK_CADDY), 200);
}

#[test]
fn the_mug_microwave_expert_puts_the_mug_in_and_shuts_the_door() {
    assert_success(expert_episode(MUG_MICROWAVE), 430);
}

fn pids(env: &BridgeEnv) -> Vec<u32> {
    env.worker_pids().into_iter().map(|p| p.unwrap()).collect()
}

#[test]
fn a_worker_killed_mid_episode_is_restarted_and_its_episode_fails() {
    let s = suite(vec![SOUP_CHEESE], &[], 1);
    let mut env = s.make_env(&[0]).unwrap();
    env.reset(0, ep(1)).unwrap();
    let start = obs(&env, 0);
    let a = [0.2, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0];
    assert!(!step(&mut env, &[0], &a)[0].done());
    let before = pids(&env);
    common::signal(before[0], "KILL");
    let out = step(&mut env, &[0], &a)[0];
    assert!(out.truncated && out.failed && !out.terminated, "{out:?}");
    let inc = env.incidents();
    assert_eq!(inc.len(), 1);
    assert_eq!(inc[0].failed_episodes, vec![(0, ep(1))]);
    assert!(inc[0].status.contains("signal: 9"), "{}", inc[0].status);
    assert_ne!(pids(&env)[0], before[0]);
    // The restarted worker serves the same initial state as before.
    env.reset(0, ep(1)).unwrap();
    assert_eq!(obs(&env, 0), start);
    assert!(!step(&mut env, &[0], &a)[0].done());
}

#[test]
fn a_solver_divergence_ends_the_episode_unsuccessfully_not_silently_reset() {
    let s = suite(vec![BOOK_CADDY], &[], 1);
    let mut env = s.make_env(&[0]).unwrap();
    let zero = [0.0f32; 7];
    // An ordinary initial state: its first steps go on.
    env.reset(0, ep(0)).unwrap();
    let start = obs(&env, 0);
    for _ in 0..3 {
        let out = step(&mut env, &[0], &zero)[0];
        assert!(!out.done() && !out.failed, "{out:?}");
    }
    // Initial state 18 (episode 18): MuJoCo's solver diverges on the first step after settling
    // (mjWARN_BADQACC, whatever the action) and MuJoCo resets its own data; that step ends the
    // episode as a terminal non-success — not `failed`, which would make every scan holding
    // this deterministic episode incomplete.
    env.reset(0, ep(18)).unwrap();
    let (steps, out) = (1..=5)
        .map(|k| (k, step(&mut env, &[0], &zero)[0]))
        .find(|(_, o)| o.done())
        .expect("the episode ends within 5 steps");
    assert_eq!(steps, 1, "{out:?}");
    assert!(
        out.env_terminal
            && out.truncated
            && !out.failed
            && !out.terminated
            && !out.success()
            && out.reward == 0.0,
        "{out:?}"
    );
    let f = env.failures();
    assert_eq!(f.len(), 1, "{f:?}");
    assert_eq!((f[0].slot, f[0].episode), (0, ep(18)));
    let why = f[0].reason.as_deref().expect("the worker gives its reason");
    for part in [
        "libero_10 task STUDY_SCENE1_pick_up_the_book",
        "initial state 18",
        "mjWARN_BADQACC",
        "mj_resetData",
    ] {
        assert!(why.contains(part), "{part:?} not in {why}");
    }
    assert!(env.incidents().is_empty(), "the worker did not die");
    // The same worker serves the next episode as before.
    env.reset(0, ep(0)).unwrap();
    assert_eq!(obs(&env, 0), start);
    let out = step(&mut env, &[0], &zero)[0];
    assert!(!out.done() && !out.failed, "{out:?}");
}
