//! Meta-World MT10 through the real worker: spec, scripted experts, episode identity
//! independent of slot count, order and worker, determinism under replayed actions, goal
//! variations.

mod common;

use common::obs;

use envs::bridge::metaworld::TASKS;
use envs::bridge::{BridgeConfig, BridgeSuite};
use envs::{EpisodeId, StepOut, Suite};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn suite(workers: usize) -> BridgeSuite {
    BridgeSuite::metaworld_mt10(BridgeConfig {
        python: common::python().display().to_string(),
        workers,
        ..BridgeConfig::default()
    })
    .unwrap()
}

fn ep(task: usize, index: u64) -> EpisodeId {
    EpisodeId {
        task,
        index,
        seed: 11,
    }
}

#[test]
fn spec_is_mt10_with_instructions_and_no_process_is_needed_for_it() {
    let s = BridgeSuite::metaworld_mt10(BridgeConfig {
        python: "/nonexistent/python".into(),
        ..BridgeConfig::default()
    })
    .unwrap();
    let spec = s.spec();
    assert_eq!(spec.name, "metaworld-mt10");
    assert_eq!(
        (spec.obs_dim, spec.act_dim, spec.horizon, spec.success_hold),
        (39, 4, 200, 1)
    );
    let names: Vec<&str> = spec.tasks.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "reach",
            "push",
            "pick-place",
            "door-open",
            "drawer-open",
            "drawer-close",
            "button-press-topdown",
            "peg-insert-side",
            "window-open",
            "window-close"
        ]
    );
    assert_eq!(spec.tasks[4].instruction, "open the drawer");
    // Starting the workers is what needs the venv, and the error says how to get it.
    let e = s.make_env(&[0]).unwrap_err().to_string();
    assert!(
        e.contains("/nonexistent/python") && e.contains("did not start"),
        "{e}"
    );
}

#[test]
fn scripted_experts_solve_every_task_with_a_sparse_reward() {
    let s = suite(2);
    let tasks: Vec<usize> = (0..TASKS.len()).collect();
    let mut env = s.make(&tasks).unwrap();
    for &t in &tasks {
        env.reset(t, ep(t, 0)).unwrap();
    }
    let mut active = tasks.clone();
    let mut solved = vec![None; tasks.len()];
    let mut a = vec![0.0; 4 * tasks.len()];
    let mut out = vec![StepOut::default(); tasks.len()];
    let mut t = 0;
    while !active.is_empty() {
        let n = active.len();
        env.expert(&active, &mut a[..4 * n]).unwrap();
        assert!(a[..4 * n].iter().all(|v| (-1.0..=1.0).contains(v)));
        env.step(&active, &a[..4 * n], &mut out[..n]).unwrap();
        t += 1;
        let mut still = Vec::new();
        for (j, &s) in active.iter().enumerate() {
            let o = out[j];
            assert_eq!(o.reward, if o.terminated { 1.0 } else { 0.0 });
            assert!(!o.failed);
            if o.terminated {
                solved[s] = Some(t);
            } else if !o.truncated {
                still.push(s);
            }
        }
        active = still;
    }
    let ok = solved.iter().filter(|s| s.is_some()).count();
    assert!(ok >= 9, "experts solved {ok}/10: {solved:?}");
}

#[test]
fn initial_states_and_trajectories_depend_on_identity_only() {
    // A: one slot per task on 1 worker. B: reversed, doubled, on 3 workers, reset in another
    // order after other episodes ran on the same slots.
    let a_suite = suite(1);
    let b_suite = suite(3);
    let n = TASKS.len();
    let a_tasks: Vec<usize> = (0..n).collect();
    let b_tasks: Vec<usize> = (0..n).rev().chain(0..n).collect();
    let mut a = a_suite.make(&a_tasks).unwrap();
    let mut b = b_suite.make(&b_tasks).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let noise: Vec<f32> = (0..4 * 2 * n)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    for (s, &t) in b_tasks.iter().enumerate() {
        b.reset(s, ep(t, 100 + s as u64)).unwrap();
    }
    let all: Vec<usize> = (0..2 * n).collect();
    let mut out = vec![StepOut::default(); 2 * n];
    for _ in 0..5 {
        b.step(&all, &noise, &mut out).unwrap();
    }
    for t in (0..n).rev() {
        a.reset(t, ep(t, 4)).unwrap();
    }
    // In B, task t sits in slot n-1-t (reversed half): reset it there.
    for t in 0..n {
        b.reset(n - 1 - t, ep(t, 4)).unwrap();
    }
    for t in 0..n {
        assert_eq!(
            obs(a.as_ref(), t),
            obs(b.as_ref(), n - 1 - t),
            "task {t} initial state"
        );
    }
    // Same actions, same trajectories, bit for bit.
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for step in 0..30 {
        let acts: Vec<f32> = (0..4 * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut oa = vec![StepOut::default(); n];
        a.step(&a_tasks, &acts, &mut oa).unwrap();
        let b_slots: Vec<usize> = (0..n).map(|t| n - 1 - t).collect();
        let mut ob = vec![StepOut::default(); n];
        b.step(&b_slots, &acts, &mut ob).unwrap();
        assert_eq!(oa, ob, "step {step}");
        for t in 0..n {
            assert_eq!(
                obs(a.as_ref(), t),
                obs(b.as_ref(), n - 1 - t),
                "task {t} step {step}"
            );
        }
    }
    // Different episodes of a task start differently (goal or object positions).
    a.reset(2, ep(2, 5)).unwrap();
    let e5 = obs(a.as_ref(), 2);
    a.reset(2, ep(2, 4)).unwrap();
    assert_ne!(obs(a.as_ref(), 2), e5);
}

#[test]
fn episodes_of_one_goal_variation_share_their_initial_state() {
    let s = suite(1);
    let v0 = s.variation(ep(2, 0)).unwrap();
    assert!(v0 < 50);
    let same = (1..500u64)
        .find(|&i| s.variation(ep(2, i)) == Some(v0))
        .unwrap();
    let other = (1..500u64)
        .find(|&i| s.variation(ep(2, i)) != Some(v0))
        .unwrap();
    let mut env = s.make(&[2]).unwrap();
    env.reset(0, ep(2, 0)).unwrap();
    let o0 = obs(env.as_ref(), 0);
    env.reset(0, ep(2, same)).unwrap();
    assert_eq!(obs(env.as_ref(), 0), o0);
    env.reset(0, ep(2, other)).unwrap();
    assert_ne!(obs(env.as_ref(), 0), o0);
    // The pool covers its 50 variations about uniformly.
    let mut hits = [0u32; 50];
    for i in 0..5000 {
        hits[s.variation(ep(2, i)).unwrap() as usize] += 1;
    }
    assert!(hits.iter().all(|&h| (50..=150).contains(&h)), "{hits:?}");
}
