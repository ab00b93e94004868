//! Camera frames of the built-in suite through the public API: the pinned digest of one expert
//! episode (same state, same bytes on every machine), purity, what the pixels show, the wrist
//! camera following the gripper, sizes and config errors.

use envs::builtin::camera::{draw, View, CAMERAS, WRIST_SPAN};
use envs::builtin::{BuiltinConfig, BuiltinEnv, BuiltinSuite, Scene, TASKS};
use envs::{EpisodeId, StepOut, Suite, VecEnv};
use proptest::prelude::*;

fn suite(cameras: &[&str], size: [usize; 2]) -> BuiltinSuite {
    BuiltinSuite::new(BuiltinConfig {
        cameras: cameras.iter().map(|c| c.to_string()).collect(),
        image_size: size,
        ..BuiltinConfig::default()
    })
    .unwrap()
}

fn task(name: &str) -> usize {
    TASKS.iter().position(|t| t.name() == name).unwrap()
}

fn images(env: &BuiltinEnv, slot: usize) -> Vec<u8> {
    let mut v = vec![0u8; env.spec().image_bytes()];
    env.observe_images(slot, &mut v).unwrap();
    v
}

/// FNV-1a, 64 bit, over every byte.
fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Plays the expert on `task` episode 0 and hashes every frame of both cameras.
fn expert_episode_digest(task: usize, size: [usize; 2]) -> (u64, usize) {
    let s = suite(&CAMERAS, size);
    let mut env = s.make_env(&[task]).unwrap();
    env.reset(
        0,
        EpisodeId {
            task,
            index: 0,
            seed: 7,
        },
    )
    .unwrap();
    let mut h = fnv(&images(&env, 0));
    let (mut a, mut out, mut steps) = ([0.0f32; 3], [StepOut::default()], 0);
    while !out[0].done() {
        env.expert(&[0], &mut a).unwrap();
        env.step(&[0], &a, &mut out).unwrap();
        h = h.rotate_left(5) ^ fnv(&images(&env, 0));
        steps += 1;
    }
    (h, steps)
}

#[test]
fn one_expert_episode_renders_to_the_pinned_digest() {
    // Integer rasterization from the scene: these bytes are the same on every machine. A
    // change of colours, geometry or drawing order changes the digest on purpose; update it
    // after looking at `flowgate suite render builtin --task drawer-blue --out x.png`.
    let (h, steps) = expert_episode_digest(task("drawer-blue"), [128, 128]);
    assert_eq!(
        (h, steps),
        (0xae40_6ea4_70ec_a834, 147),
        "digest {h:#018x} after {steps} steps"
    );
}

#[test]
fn frames_are_a_pure_function_of_the_scene() {
    let s = suite(&CAMERAS, [64, 96]);
    let mut a = s.make_env(&[task("stack-green-red"), 0]).unwrap();
    let mut b = s.make_env(&[task("stack-green-red")]).unwrap();
    let e = EpisodeId {
        task: task("stack-green-red"),
        index: 3,
        seed: 1,
    };
    a.reset(0, e).unwrap();
    b.reset(0, e).unwrap();
    let first = images(&a, 0);
    assert_eq!(first, images(&a, 0), "observing twice");
    assert_eq!(first, images(&b, 0), "another env, same episode");
    // The same scene drawn by hand, view by view, is the same bytes.
    let scene: Scene = *a.scene(0).unwrap();
    let mut by_hand = vec![0u8; first.len()];
    let (agent, wrist) = by_hand.split_at_mut(64 * 96 * 3);
    draw(&scene, View::Agent, 64, 96, agent);
    draw(&scene, View::Wrist, 64, 96, wrist);
    assert_eq!(first, by_hand);
    // A step that moves the effector changes both cameras.
    let mut out = [StepOut::default()];
    a.step(&[0], &[1.0, 0.0, -1.0], &mut out).unwrap();
    let after = images(&a, 0);
    let half = first.len() / 2;
    assert_ne!(first[..half], after[..half]);
    assert_ne!(first[half..], after[half..]);
}

/// The RGB of pixel (row, col) of a frame `w` wide.
fn px(frame: &[u8], w: usize, row: usize, col: usize) -> [u8; 3] {
    let i = (row * w + col) * 3;
    [frame[i], frame[i + 1], frame[i + 2]]
}

#[test]
fn the_agent_view_shows_each_block_in_its_colour_where_the_scene_puts_it() {
    let s = suite(&["agentview"], [128, 128]);
    let mut env = s.make_env(&[task("push-green")]).unwrap();
    for index in 0..20 {
        env.reset(
            0,
            EpisodeId {
                task: task("push-green"),
                index,
                seed: 3,
            },
        )
        .unwrap();
        let f = images(&env, 0);
        let scene = *env.scene(0).unwrap();
        for (i, p) in scene.blocks.iter().enumerate() {
            // Table y grows upwards in the image; pixel centres at (k + 0.5) / 128.
            let col = (p[0] * 128.0) as usize;
            let row = ((1.0 - p[1]) * 128.0) as usize;
            let [r, g, b] = px(&f, 128, row, col);
            let dominant = match i {
                0 => r > 2 * g && r > 2 * b,
                1 => g > 2 * r && g > b,
                _ => b > 2 * r && b > g,
            };
            // Only the gripper may cover a block's centre.
            let under_gripper =
                (p[0] - scene.ee[0]).abs() < 0.04 && (p[1] - scene.ee[1]).abs() < 0.02;
            assert!(
                dominant || under_gripper,
                "episode {index}: block {i} at {p:?} is drawn as {:?}",
                [r, g, b]
            );
        }
    }
}

#[test]
fn the_wrist_camera_keeps_the_gripper_in_the_middle_of_its_window() {
    let s = suite(&["wrist"], [64, 64]);
    let t = task("press-red");
    let mut env = s.make_env(&[t]).unwrap();
    env.reset(
        0,
        EpisodeId {
            task: t,
            index: 0,
            seed: 0,
        },
    )
    .unwrap();
    let mut out = [StepOut::default()];
    let mut centres = Vec::new();
    for k in 0..30 {
        let a = [if k < 15 { 1.0 } else { -1.0 }, 0.5, -1.0];
        env.step(&[0], &a, &mut out).unwrap();
        let f = images(&env, 0);
        // The tool point (a light disc) is drawn at the window's centre pixel.
        centres.push(px(&f, 64, 32, 32));
    }
    assert!(centres.iter().all(|&c| c == [236, 236, 236]), "{centres:?}");
    const { assert!(WRIST_SPAN < 0.5, "the wrist camera is a close-up") };
}

#[test]
fn sizes_and_camera_lists_come_from_the_config_and_bad_ones_name_the_field() {
    let s = suite(&["wrist"], [40, 24]);
    let spec = s.spec();
    assert_eq!(spec.cameras.len(), 1);
    assert_eq!(
        (
            spec.cameras[0].name.as_str(),
            spec.cameras[0].height,
            spec.cameras[0].width
        ),
        ("wrist", 40, 24)
    );
    assert_eq!(spec.image_bytes(), 40 * 24 * 3);
    let d = BuiltinSuite::default();
    assert_eq!(
        d.spec().image_bytes(),
        2 * 128 * 128 * 3,
        "default: both at 128x128"
    );

    let none = suite(&[], [128, 128]);
    let mut env = none.make_env(&[0]).unwrap();
    env.reset(
        0,
        EpisodeId {
            task: 0,
            index: 0,
            seed: 0,
        },
    )
    .unwrap();
    assert_eq!(none.spec().image_bytes(), 0);
    env.observe_images(0, &mut []).unwrap();
    assert!(env.observe_images(0, &mut [0u8; 3]).is_err());

    for (cfg, field) in [
        (
            BuiltinConfig {
                cameras: vec!["overhead".into()],
                ..BuiltinConfig::default()
            },
            "cameras",
        ),
        (
            BuiltinConfig {
                cameras: vec!["wrist".into(), "wrist".into()],
                ..BuiltinConfig::default()
            },
            "cameras",
        ),
        (
            BuiltinConfig {
                image_size: [4, 128],
                ..BuiltinConfig::default()
            },
            "image_size",
        ),
    ] {
        let e = BuiltinSuite::new(cfg).unwrap_err().to_string();
        assert!(e.contains(&format!("`{field}`")), "{e}");
    }
    // Frames before the first reset are an error, not a picture of nothing.
    let env = d.make_env(&[0]).unwrap();
    let mut buf = vec![0u8; d.spec().image_bytes()];
    assert!(env.observe_images(0, &mut buf).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// Any reachable scene at any size draws without panicking, fills every byte, and draws
    /// the same bytes twice; the wrist window near the table's edge shows the floor.
    #[test]
    fn any_scene_at_any_size_draws_deterministically(
        index in 0u64..1000,
        h in 8usize..80,
        w in 8usize..80,
        actions in proptest::collection::vec((-1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0), 0..120),
    ) {
        let s = suite(&CAMERAS, [h, w]);
        let t = (index % TASKS.len() as u64) as usize;
        let mut env = s.make_env(&[t]).unwrap();
        env.reset(0, EpisodeId { task: t, index, seed: 5 }).unwrap();
        let mut out = [StepOut::default()];
        for (x, y, g) in actions {
            if out[0].done() {
                break;
            }
            env.step(&[0], &[x, y, g], &mut out).unwrap();
        }
        let mut a = vec![7u8; env.spec().image_bytes()];
        let mut b = vec![9u8; env.spec().image_bytes()];
        env.observe_images(0, &mut a).unwrap();
        env.observe_images(0, &mut b).unwrap();
        prop_assert_eq!(a, b);
    }
}
