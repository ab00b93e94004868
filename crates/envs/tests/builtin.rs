//! The built-in suite through the public `Suite`/`VecEnv` API: episode identity, success-hold
//! and time-limit semantics, errors, expert and random-policy success rates, bounds.

mod common;

use common::obs;
use envs::builtin::{BuiltinConfig, BuiltinEnv, BuiltinSuite, ACT_DIM, OBS_DIM, OBS_FIELDS, TASKS};
use envs::{EnvError, EpisodeId, StepOut, Suite, VecEnv};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

const PRESS_RED: usize = 0;

fn ep(task: usize, index: u64) -> EpisodeId {
    EpisodeId {
        task,
        index,
        seed: 42,
    }
}

fn step1(env: &mut dyn VecEnv, slot: usize, a: [f32; 3]) -> StepOut {
    let mut out = [StepOut::default()];
    env.step(&[slot], &a, &mut out).unwrap();
    out[0]
}

fn expert1(env: &mut dyn VecEnv, slot: usize) -> [f32; 3] {
    let mut a = [0.0; 3];
    env.expert(&[slot], &mut a).unwrap();
    a
}

#[test]
fn spec_lists_eight_distinct_tasks_with_the_shared_shapes() {
    let suite = BuiltinSuite::default();
    let spec = suite.spec();
    assert_eq!(spec.name, "builtin");
    assert_eq!(
        (spec.obs_dim, spec.act_dim, spec.horizon, spec.success_hold),
        (32, 3, 480, 10)
    );
    assert_eq!(OBS_FIELDS.len(), spec.obs_dim);
    assert_eq!(spec.tasks.len(), 8);
    for (i, a) in spec.tasks.iter().enumerate() {
        for b in &spec.tasks[i + 1..] {
            assert_ne!(a.name, b.name);
            assert_ne!(a.instruction, b.instruction);
        }
    }
    assert_eq!(spec.tasks[PRESS_RED].instruction, "press the red button");
}

#[test]
fn initial_state_is_independent_of_slot_count_position_and_other_slots() {
    let suite = BuiltinSuite::default();
    for task in 0..TASKS.len() {
        let mut alone = suite.make(&[task]).unwrap();
        alone.reset(0, ep(task, 3)).unwrap();
        let want = obs(alone.as_ref(), 0);

        // The same episode in slot 4 of a 14-slot env, after the other slots ran and reset in
        // a different order, and after slot 4 itself played an earlier episode.
        let mut tasks: Vec<usize> = (0..14).map(|i| (i * 5 + 1) % TASKS.len()).collect();
        tasks[4] = task;
        let mut big = suite.make(&tasks).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(task as u64);
        for s in (0..14).rev() {
            big.reset(s, ep(tasks[s], 9)).unwrap();
        }
        let slots: Vec<usize> = (0..14).collect();
        let mut out = vec![StepOut::default(); 14];
        for _ in 0..25 {
            let a: Vec<f32> = (0..14 * ACT_DIM)
                .map(|_| rng.random_range(-1.0..=1.0))
                .collect();
            big.step(&slots, &a, &mut out).unwrap();
        }
        for s in [7, 4, 0, 13] {
            big.reset(s, ep(tasks[s], 3)).unwrap();
        }
        assert_eq!(obs(big.as_ref(), 4), want, "task {task}");

        // And the episodes evolve identically under identical actions.
        for t in 0..60 {
            let a = [
                ((t * 7) % 5) as f32 / 2.0 - 1.0,
                ((t * 3) % 7) as f32 / 3.0 - 1.0,
                if t % 9 < 5 { 1.0 } else { -1.0 },
            ];
            let o1 = step1(alone.as_mut(), 0, a);
            let o2 = step1(big.as_mut(), 4, a);
            assert_eq!(o1, o2);
            assert_eq!(
                obs(alone.as_ref(), 0),
                obs(big.as_ref(), 4),
                "task {task}, step {t}"
            );
            if o1.done() {
                break;
            }
        }
    }
}

#[test]
fn initial_states_differ_across_index_seed_and_task_but_repeat_exactly() {
    let suite = BuiltinSuite::default();
    let mut env = suite.make(&[1, 1, 2]).unwrap();
    env.reset(0, ep(1, 0)).unwrap();
    env.reset(1, ep(1, 1)).unwrap();
    let (a, b) = (obs(env.as_ref(), 0), obs(env.as_ref(), 1));
    assert_ne!(a, b);
    env.reset(
        1,
        EpisodeId {
            task: 1,
            index: 0,
            seed: 43,
        },
    )
    .unwrap();
    assert_ne!(obs(env.as_ref(), 1), a);
    env.reset(2, ep(2, 0)).unwrap();
    assert_ne!(obs(env.as_ref(), 2), a);
    env.reset(1, ep(1, 0)).unwrap();
    assert_eq!(obs(env.as_ref(), 1), a);
}

/// Drives `press-red` with the expert until the predicate has held `k` steps.
fn press_until_streak(env: &mut BuiltinEnv, k: usize) -> Vec<StepOut> {
    let mut outs = vec![];
    while env.progress(0).unwrap().streak < k {
        let a = expert1(env, 0);
        outs.push(step1(env, 0, a));
        assert!(outs.len() < 400, "the expert never reached the button");
    }
    outs
}

#[test]
fn success_needs_the_predicate_for_hold_consecutive_steps_and_a_break_resets_the_streak() {
    let suite = BuiltinSuite::default();
    let mut env = suite.make_env(&[PRESS_RED]).unwrap();
    env.reset(0, ep(PRESS_RED, 0)).unwrap();
    let outs = press_until_streak(&mut env, 6);
    assert!(outs.iter().all(|o| o.reward == 0.0 && !o.done()));
    // Open the gripper for one step: the predicate fails and the streak starts over.
    let o = step1(&mut env, 0, [0.0, 0.0, -1.0]);
    assert_eq!((o.reward, o.done()), (0.0, false));
    assert_eq!(env.progress(0).unwrap().streak, 0);
    // Press again: the reward comes exactly on the 10th consecutive step, not before.
    let mut streak_before = 0;
    loop {
        let a = expert1(&mut env, 0);
        let o = step1(&mut env, 0, a);
        let p = env.progress(0).unwrap();
        if o.done() {
            assert!(o.terminated && !o.truncated && !o.failed);
            assert_eq!(o.reward, 1.0);
            assert_eq!(p.streak, 10);
            assert_eq!(streak_before, 9);
            break;
        }
        assert_eq!(o.reward, 0.0);
        assert!(p.streak < 10);
        streak_before = p.streak;
    }
    // A finished episode refuses further steps until reset.
    let mut out = [StepOut::default()];
    let err = env.step(&[0], &[0.0, 0.0, 1.0], &mut out).unwrap_err();
    assert!(
        matches!(err, EnvError::EpisodeOver { slot: 0, .. }),
        "{err}"
    );
    env.reset(0, ep(PRESS_RED, 1)).unwrap();
    assert_eq!(
        env.progress(0).unwrap(),
        envs::builtin::Progress {
            steps: 0,
            streak: 0,
            done: false
        }
    );
    step1(&mut env, 0, [0.0, 0.0, 0.0]);
}

#[test]
fn hold_of_one_succeeds_on_the_first_step_the_predicate_holds() {
    let suite = BuiltinSuite::new(BuiltinConfig {
        success_hold: 1,
        ..BuiltinConfig::default()
    })
    .unwrap();
    let mut env = suite.make_env(&[PRESS_RED]).unwrap();
    env.reset(0, ep(PRESS_RED, 0)).unwrap();
    loop {
        let a = expert1(&mut env, 0);
        let o = step1(&mut env, 0, a);
        let scene = *env.scene(0).unwrap();
        let cfg = BuiltinConfig::default();
        let steady = scene.moved <= cfg.steady_hand * cfg.max_step;
        let pressing = steady && scene.closed && {
            let d = [
                scene.ee[0] - scene.buttons[0][0],
                scene.ee[1] - scene.buttons[0][1],
            ];
            (d[0] * d[0] + d[1] * d[1]).sqrt() < cfg.button_radius
        };
        assert_eq!(o.terminated, pressing);
        if o.done() {
            assert_eq!(o.reward, 1.0);
            break;
        }
    }
}

#[test]
fn time_limit_truncates_at_the_horizon_without_reward() {
    let suite = BuiltinSuite::default();
    let mut env = suite.make(&[3]).unwrap();
    env.reset(0, ep(3, 0)).unwrap();
    for t in 1..=480 {
        let o = step1(env.as_mut(), 0, [0.0, 0.0, -1.0]);
        assert_eq!(o.reward, 0.0);
        assert!(!o.terminated);
        assert_eq!(o.truncated, t == 480, "step {t}");
    }
}

#[test]
fn success_on_the_last_allowed_step_is_a_termination_not_a_truncation() {
    // Find how long the expert takes on one episode, then set the horizon to exactly that.
    let suite = BuiltinSuite::default();
    let mut env = suite.make_env(&[4]).unwrap();
    env.reset(0, ep(4, 2)).unwrap();
    let len = loop {
        let a = expert1(&mut env, 0);
        if step1(&mut env, 0, a).done() {
            break env.progress(0).unwrap().steps;
        }
    };
    for (horizon, want_success) in [(len, true), (len - 1, false)] {
        let suite = BuiltinSuite::new(BuiltinConfig {
            horizon,
            ..BuiltinConfig::default()
        })
        .unwrap();
        let mut env = suite.make_env(&[4]).unwrap();
        env.reset(0, ep(4, 2)).unwrap();
        let o = loop {
            let a = expert1(&mut env, 0);
            let o = step1(&mut env, 0, a);
            if o.done() {
                break o;
            }
        };
        assert_eq!(env.progress(0).unwrap().steps, horizon);
        assert_eq!(
            (o.terminated, o.truncated, o.reward),
            (
                want_success,
                !want_success,
                if want_success { 1.0 } else { 0.0 }
            )
        );
    }
}

#[test]
fn errors_name_the_slot_task_and_shape() {
    let suite = BuiltinSuite::default();
    let e = suite.make(&[0, 8]).err().unwrap();
    assert!(
        matches!(
            e,
            EnvError::NoSuchTask {
                task: 8,
                tasks: 8,
                ..
            }
        ),
        "{e}"
    );
    let mut env = suite.make(&[0, 1]).unwrap();
    let mut out = [StepOut::default(); 2];
    let mut o = vec![0.0; OBS_DIM];

    let e = env.step(&[0], &[0.0; 3], &mut out[..1]).unwrap_err();
    assert!(matches!(e, EnvError::NotReset { slot: 0, .. }), "{e}");
    let e = env.observe(1, &mut o).unwrap_err();
    assert!(matches!(e, EnvError::NotReset { slot: 1, .. }), "{e}");
    let e = env.reset(1, ep(0, 0)).unwrap_err();
    assert!(
        matches!(
            e,
            EnvError::WrongTask {
                slot: 1,
                bound: 1,
                asked: 0,
                ..
            }
        ),
        "{e}"
    );
    assert_eq!(
        e.to_string(),
        "builtin: slot 1 is bound to task 1, cannot reset it to an episode of task 0"
    );
    let e = env.reset(1, ep(9, 0)).unwrap_err();
    assert!(matches!(e, EnvError::NoSuchTask { task: 9, .. }), "{e}");
    let e = env.reset(2, ep(0, 0)).unwrap_err();
    assert!(
        matches!(
            e,
            EnvError::SlotOutOfRange {
                slot: 2,
                slots: 2,
                ..
            }
        ),
        "{e}"
    );

    env.reset(0, ep(0, 0)).unwrap();
    env.reset(1, ep(1, 0)).unwrap();
    let e = env.step(&[0, 1], &[0.0; 5], &mut out).unwrap_err();
    assert!(
        matches!(
            e,
            EnvError::Shape {
                what: "actions",
                got: 5,
                expected: 6,
                ..
            }
        ),
        "{e}"
    );
    let e = env.step(&[0, 1], &[0.0; 6], &mut out[..1]).unwrap_err();
    assert!(
        matches!(
            e,
            EnvError::Shape {
                what: "step outputs",
                got: 1,
                expected: 2,
                ..
            }
        ),
        "{e}"
    );
    let e = env.step(&[0, 2], &[0.0; 6], &mut out).unwrap_err();
    assert!(matches!(e, EnvError::SlotOutOfRange { slot: 2, .. }), "{e}");
    let e = env.step(&[1, 1], &[0.0; 6], &mut out).unwrap_err();
    assert!(matches!(e, EnvError::DuplicateSlot { slot: 1, .. }), "{e}");
    let e = env.observe(0, &mut o[..31]).unwrap_err();
    assert!(
        matches!(
            e,
            EnvError::Shape {
                what: "observation",
                got: 31,
                expected: 32,
                ..
            }
        ),
        "{e}"
    );
    let mut a = [0.0; 5];
    let e = env.expert(&[0, 1], &mut a).unwrap_err();
    assert!(
        matches!(
            e,
            EnvError::Shape {
                what: "expert actions",
                got: 5,
                expected: 6,
                ..
            }
        ),
        "{e}"
    );
    let mut a = [0.0; 3];
    let e = env.expert(&[5], &mut a).unwrap_err();
    assert!(matches!(e, EnvError::SlotOutOfRange { slot: 5, .. }), "{e}");

    for (k, bad) in [(0, f32::NAN), (2, f32::INFINITY), (1, f32::NEG_INFINITY)] {
        let mut act = [0.5f32; 6];
        act[3 + k] = bad;
        let e = env.step(&[0, 1], &act, &mut out).unwrap_err();
        match &e {
            EnvError::BadAction {
                slot: 1, reason, ..
            } => assert!(reason.contains(&format!("component {k}")), "{e}"),
            _ => panic!("wrong error {e}"),
        }
    }
}

#[test]
fn a_refused_step_leaves_every_slot_unchanged() {
    let suite = BuiltinSuite::default();
    let mut env = suite.make(&[0, 1]).unwrap();
    env.reset(0, ep(0, 0)).unwrap();
    env.reset(1, ep(1, 0)).unwrap();
    let before = (obs(env.as_ref(), 0), obs(env.as_ref(), 1));
    let mut out = [StepOut::default(); 2];
    // Slot 0's action is fine; slot 1's is NaN: nothing may move, not even slot 0.
    assert!(env
        .step(&[0, 1], &[1.0, 1.0, 1.0, f32::NAN, 0.0, 0.0], &mut out)
        .is_err());
    assert_eq!((obs(env.as_ref(), 0), obs(env.as_ref(), 1)), before);
    // The same call without the NaN advances both; the step counts show one step each.
    env.step(&[0, 1], &[1.0, 1.0, 1.0, 0.0, 0.0, 0.0], &mut out)
        .unwrap();
    assert_ne!(obs(env.as_ref(), 0), before.0);
}

#[test]
fn bad_config_fields_are_named() {
    for (cfg, field) in [
        (
            BuiltinConfig {
                horizon: 0,
                ..Default::default()
            },
            "horizon",
        ),
        (
            BuiltinConfig {
                success_hold: 0,
                ..Default::default()
            },
            "success_hold",
        ),
        (
            BuiltinConfig {
                success_hold: 481,
                ..Default::default()
            },
            "success_hold",
        ),
        (
            BuiltinConfig {
                max_step: f32::NAN,
                ..Default::default()
            },
            "max_step",
        ),
        (
            BuiltinConfig {
                max_step: 0.0,
                ..Default::default()
            },
            "max_step",
        ),
        (
            BuiltinConfig {
                button_radius: 0.5,
                ..Default::default()
            },
            "button_radius",
        ),
        (
            BuiltinConfig {
                stack_tolerance: -0.01,
                ..Default::default()
            },
            "stack_tolerance",
        ),
    ] {
        match BuiltinSuite::new(cfg) {
            Err(EnvError::BadConfig { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: expected BadConfig, got {other:?}"),
        }
    }
    let e = BuiltinSuite::new(BuiltinConfig {
        horizon: 0,
        ..Default::default()
    })
    .unwrap_err();
    assert_eq!(
        e.to_string(),
        "builtin: config field `horizon` = 0: must be between 1 and 2^32 - 1"
    );
}

#[test]
fn config_deserializes_with_defaults_and_refuses_unknown_fields() {
    let c: BuiltinConfig = serde_json::from_str(r#"{"horizon": 200}"#).unwrap();
    assert_eq!(
        c,
        BuiltinConfig {
            horizon: 200,
            ..BuiltinConfig::default()
        }
    );
    let e = serde_json::from_str::<BuiltinConfig>(r#"{"horizn": 200}"#).unwrap_err();
    assert!(e.to_string().contains("horizn"), "{e}");
}

/// Success rate over `episodes` episodes of `task` with the expert plus N(0, std) action noise
/// clamped to [-1, 1]; `None` = uniform-random actions.
fn success_rate(task: usize, episodes: u64, noise: Option<f32>) -> f64 {
    let suite = BuiltinSuite::default();
    let mut env = suite.make(&[task]).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1000 + task as u64);
    let mut wins = 0;
    for index in 0..episodes {
        env.reset(
            0,
            EpisodeId {
                task,
                index,
                seed: 5,
            },
        )
        .unwrap();
        loop {
            let a = match noise {
                Some(std) => {
                    let mut a = expert1(env.as_mut(), 0);
                    if std > 0.0 {
                        let n = Normal::new(0.0, std).unwrap();
                        a.iter_mut()
                            .for_each(|v| *v = (*v + n.sample(&mut rng)).clamp(-1.0, 1.0));
                    }
                    a
                }
                None => [
                    rng.random_range(-1.0..=1.0),
                    rng.random_range(-1.0..=1.0),
                    rng.random_range(-1.0..=1.0),
                ],
            };
            let o = step1(env.as_mut(), 0, a);
            if o.done() {
                wins += o.terminated as u64;
                break;
            }
        }
    }
    wins as f64 / episodes as f64
}

#[test]
fn noise_free_expert_succeeds_on_every_task() {
    for (task, t) in TASKS.iter().enumerate() {
        let r = success_rate(task, 50, Some(0.0));
        assert!(r >= 0.95, "{}: expert success {r}", t.name());
    }
}

#[test]
fn expert_mostly_succeeds_under_action_noise_0_3() {
    for (task, t) in TASKS.iter().enumerate() {
        let r = success_rate(task, 50, Some(0.3));
        assert!(r >= 0.9, "{}: noisy expert success {r}", t.name());
    }
}

#[test]
fn tasks_differ_in_how_forgiving_they_are_to_action_noise() {
    // Holding a button needs a steady hand, so the press tasks lose episodes at σ = 0.5 while
    // the drawer tasks do not; at σ = 0.7 presses all but fail and stacking still mostly works.
    let at = |task: usize, std: f32| success_rate(task, 50, Some(std));
    let press = at(0, 0.5);
    assert!((0.4..0.9).contains(&press), "press-red at σ=0.5: {press}");
    assert!(at(1, 0.5) >= 0.95, "open-drawer at σ=0.5");
    assert!(at(0, 0.7) <= 0.1, "press-red at σ=0.7");
    assert!(at(6, 0.7) >= 0.9, "stack-green-red at σ=0.7");
}

#[test]
fn uniform_random_policy_almost_never_succeeds() {
    for (task, t) in TASKS.iter().enumerate() {
        let r = success_rate(task, 50, None);
        assert!(r <= 0.04, "{}: random success {r}", t.name());
    }
}

#[test]
fn render_draws_the_scene_and_names_the_task() {
    let suite = BuiltinSuite::default();
    let mut env = suite.make_env(&[6]).unwrap();
    env.reset(0, ep(6, 0)).unwrap();
    let r = env.render(0).unwrap();
    let lines: Vec<&str> = r.lines().collect();
    assert!(lines[0].starts_with(
        "slot 0: stack-green-red \"stack the green block on the red block\", step 0/480"
    ));
    assert_eq!(lines[1], format!("+{}+", "-".repeat(41)));
    let grid = &lines[2..23];
    assert!(grid.iter().all(|l| l.chars().count() == 43));
    for ch in ['R', 'G', 'B', 'r', 'b', 'H', '#', 'o', ':'] {
        assert!(
            grid.iter().any(|l| l.contains(ch)),
            "missing {ch:?} in\n{r}"
        );
    }
    assert!(r.contains("gripper open, holding nothing"));
    assert!(matches!(
        env.render(1),
        Err(EnvError::SlotOutOfRange { .. })
    ));
}

/// FNV-1a, 64 bit.
fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

#[test]
fn expert_episodes_render_to_the_pinned_ascii_digest() {
    // Every task's expert episode, each state drawn as ASCII and hashed: a change of what the
    // picture or its legend shows changes the digest on purpose; update it after reading
    // `render` on a few states.
    let suite = BuiltinSuite::default();
    let (mut h, mut frames) = (0u64, 0usize);
    for task in 0..TASKS.len() {
        let mut env = suite.make_env(&[task]).unwrap();
        env.reset(0, ep(task, 0)).unwrap();
        h = h.rotate_left(5) ^ fnv(env.render(0).unwrap().as_bytes());
        let mut out = StepOut::default();
        while !out.done() {
            let a = expert1(&mut env, 0);
            out = step1(&mut env, 0, a);
            h = h.rotate_left(5) ^ fnv(env.render(0).unwrap().as_bytes());
            frames += 1;
        }
    }
    assert_eq!(
        (h, frames),
        (0x46c6_0e98_e2cd_a951, 792),
        "digest {h:#018x} after {frames} steps"
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Whatever the (finite) actions, observations stay finite and inside [-1, 1].
    #[test]
    fn observations_stay_finite_and_in_bounds(
        task in 0usize..8,
        index in 0u64..1000,
        actions in proptest::collection::vec((-3.0f32..3.0, -3.0f32..3.0, -1.0f32..1.0), 1..300),
    ) {
        let suite = BuiltinSuite::default();
        let mut env = suite.make(&[task]).unwrap();
        env.reset(0, EpisodeId { task, index, seed: 0 }).unwrap();
        let check = |env: &dyn VecEnv| {
            let o = obs(env, 0);
            for (i, v) in o.iter().enumerate() {
                prop_assert!(v.is_finite() && (-1.0..=1.0).contains(v), "obs[{}] ({}) = {}", i, OBS_FIELDS[i], v);
            }
            Ok(())
        };
        check(env.as_ref())?;
        for (dx, dy, g) in actions {
            let o = step1(env.as_mut(), 0, [dx, dy, g]);
            check(env.as_ref())?;
            if o.done() { break; }
        }
    }

    /// No initial state already satisfies its task, and the expert's actions are in range.
    #[test]
    fn initial_states_are_unsolved_and_expert_actions_in_range(task in 0usize..8, index in 0u64..100_000, seed in 0u64..1000) {
        let suite = BuiltinSuite::default();
        let mut env = suite.make_env(&[task]).unwrap();
        env.reset(0, EpisodeId { task, index, seed }).unwrap();
        let s = *env.scene(0).unwrap();
        for i in 0..3 {
            for j in i + 1..3 {
                let d = ((s.blocks[i][0] - s.blocks[j][0]).powi(2) + (s.blocks[i][1] - s.blocks[j][1]).powi(2)).sqrt();
                prop_assert!(d >= 0.12);
            }
        }
        let o = step1(&mut env, 0, [0.0, 0.0, -1.0]);
        prop_assert_eq!(env.progress(0).unwrap().streak, 0);
        prop_assert!(!o.done());
        let a = expert1(&mut env, 0);
        prop_assert!(a.iter().all(|v| v.is_finite() && (-1.0..=1.0).contains(v)), "{:?}", a);
    }
}
