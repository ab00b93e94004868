use super::*;

fn hello() -> Hello {
    Hello {
        kind: "gym".into(),
        tasks: vec!["Pendulum-v1".into()],
        slots: vec![0, 0],
        horizon: 200,
        variation_seed: 3,
        env_kwargs: serde_json::Map::new(),
        python_path: vec!["/tmp/envs".into()],
        worker: 1,
        cameras: vec![CameraSpec {
            name: "agentview".into(),
            height: 2,
            width: 3,
        }],
        options: [("benchmark".to_string(), "libero_10".into())]
            .into_iter()
            .collect(),
    }
}

#[test]
fn every_request_round_trips() {
    for r in [
        Request::Hello(hello()),
        Request::Reset(vec![(0, u64::MAX, NO_VARIATION), (3, 17, 4)]),
        Request::Step {
            slots: vec![2, 0],
            act_dim: 2,
            actions: vec![0.5, -1.0, 0.25, f32::MIN_POSITIVE],
        },
        Request::Expert(vec![1, 0]),
        Request::Close,
    ] {
        assert_eq!(Request::decode(&r.encode()).unwrap(), r);
    }
}

#[test]
fn every_reply_round_trips() {
    for r in [
        Reply::Spec {
            version: VERSION,
            spec: WorkerSpec {
                tasks: vec![WorkerTask {
                    name: "reach-v3".into(),
                    obs_dim: 39,
                    act_dim: 4,
                    has_expert: true,
                    max_episode_steps: None,
                    cameras: vec![],
                    instruction: Some("reach".into()),
                }],
                versions: [("metaworld".to_string(), "3.1.1".to_string())].into(),
            },
        },
        Reply::Obs(vec![
            Observed {
                slot: 0,
                obs: vec![1.0, 2.0],
                frames: vec![0, 255, 7].into(),
            },
            Observed {
                slot: 1,
                obs: vec![],
                frames: FrameBytes::default(),
            },
        ]),
        Reply::Stepped(vec![
            Stepped {
                slot: 4,
                reward: -0.5,
                flags: FLAG_SUCCESS | FLAG_TRUNCATED,
                obs: vec![3.0; 5],
                frames: (0..=255).collect::<Vec<u8>>().into(),
            },
            Stepped {
                slot: 1,
                reward: 0.0,
                flags: FLAG_FAILED,
                obs: vec![0.0],
                frames: FrameBytes::default(),
            },
        ]),
        Reply::Actions(vec![(2, vec![0.1, 0.2, 0.3, 0.4])]),
        Reply::Bye,
        Reply::Error("Traceback: ValueError".into()),
    ] {
        assert_eq!(Reply::decode(&r.encode()).unwrap(), r);
    }
}

#[test]
fn step_layout_is_the_documented_one() {
    let p = Request::Step {
        slots: vec![7],
        act_dim: 1,
        actions: vec![1.0],
    }
    .encode();
    let mut want = vec![STEP];
    want.extend_from_slice(&1u32.to_le_bytes());
    want.extend_from_slice(&1u32.to_le_bytes());
    want.extend_from_slice(&7u32.to_le_bytes());
    want.extend_from_slice(&1.0f32.to_le_bytes());
    assert_eq!(p, want);
    assert_eq!(&frame(&p)[..4], &(want.len() as u32).to_le_bytes());
    assert_eq!(
        Request::Step {
            slots: vec![7],
            act_dim: 1,
            actions: vec![1.0],
        }
        .encode_frame(),
        frame(&p)
    );
}

#[test]
fn frames_are_raw_bytes_after_the_state_in_the_documented_layout() {
    let p = Reply::Stepped(vec![Stepped {
        slot: 2,
        reward: 0.5,
        flags: FLAG_SUCCESS,
        obs: vec![1.0],
        frames: vec![10, 20, 30, 40, 50, 60].into(),
    }])
    .encode();
    let mut want = vec![STEPPED];
    want.extend_from_slice(&1u32.to_le_bytes());
    want.extend_from_slice(&2u32.to_le_bytes());
    want.extend_from_slice(&0.5f32.to_le_bytes());
    want.push(FLAG_SUCCESS);
    want.extend_from_slice(&1u32.to_le_bytes());
    want.extend_from_slice(&1.0f32.to_le_bytes());
    want.extend_from_slice(&6u32.to_le_bytes());
    want.extend_from_slice(&[10, 20, 30, 40, 50, 60]);
    assert_eq!(p, want);
    // A frame length past the payload is refused, naming the frame.
    let mut cut = want.clone();
    cut.truncate(want.len() - 1);
    let e = Reply::decode(&cut).unwrap_err();
    assert_eq!(e.what, "STEPPED");
    assert!(e.reason.contains("does not fit"), "{}", e.reason);
}

#[test]
fn truncated_and_oversized_payloads_are_named_errors() {
    let full = Reply::Obs(vec![Observed {
        slot: 0,
        obs: vec![1.0, 2.0],
        frames: FrameBytes::default(),
    }])
    .encode();
    let e = Reply::decode(&full[..full.len() - 2]).unwrap_err();
    assert_eq!(e.what, "OBS");
    let mut long = full.clone();
    long.push(0);
    assert!(Reply::decode(&long)
        .unwrap_err()
        .reason
        .contains("trailing"));
    // A count far beyond the payload is refused before allocating.
    let mut huge = vec![OBS];
    huge.extend_from_slice(&u32::MAX.to_le_bytes());
    assert!(Reply::decode(&huge)
        .unwrap_err()
        .reason
        .contains("does not fit"));
    assert!(Reply::decode(&[42])
        .unwrap_err()
        .reason
        .contains("unknown tag 42"));
    let mut wrong = Request::Hello(hello()).encode();
    // A worker of protocol 1 (no camera frames) is refused by version, not misread.
    wrong[9..13].copy_from_slice(&1u32.to_le_bytes());
    assert!(Request::decode(&wrong)
        .unwrap_err()
        .reason
        .contains("protocol version 1, this side speaks 2"));
}

#[test]
fn the_flags_are_distinct_bits_and_a_failed_line_names_its_slot_and_reason() {
    let flags = [FLAG_SUCCESS, FLAG_TERMINATED, FLAG_TRUNCATED, FLAG_FAILED];
    assert_eq!(flags, [1, 2, 4, 8]);
    assert_eq!(flags.iter().fold(0, |a, f| a | f), 15);
    assert_eq!(
        parse_failed_line("flowgate worker: slot 3 failed: MuJoCo raised mjWARN_BADQACC \n"),
        Some((3, "MuJoCo raised mjWARN_BADQACC"))
    );
    // A reason may itself say "failed: ".
    assert_eq!(
        parse_failed_line("flowgate worker: slot 0 failed: reset failed: why"),
        Some((0, "reset failed: why"))
    );
    for other in [
        "WARNING: Nan, Inf or huge value in QACC at DOF 9.",
        "flowgate worker: slot x failed: y",
        "flowgate worker: slot 2 is fine",
    ] {
        assert_eq!(parse_failed_line(other), None, "{other}");
    }
}
