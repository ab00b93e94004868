//! Parity with LeRobot 0.6.1's SmolVLA on the committed tiny fixture
//! (scripts/lerobot/make_fixture.py): every intermediate and the final chunk within 1e-5
//! (max abs, fp32). Where `.venv-lerobot` exists, `regenerated_fixture_matches` also rebuilds
//! the fixture with LeRobot and checks it against the committed one and the Rust model.

mod common;

use std::collections::HashMap;
use std::path::Path;

use common::{build, close, fixture_dir, lerobot_python, Fixture};
use smolvla::flow::sample_ode;
use smolvla::model::make_att_2d_masks;
use smolvla::pipeline::{Processors, RawObs};
use tch::Kind;

const TOL: f64 = 1e-5;

fn raw_obs(f: &Fixture) -> RawObs {
    let mut images = HashMap::new();
    images.insert(
        "observation.images.top".to_string(),
        (f.get("image.top"), None),
    );
    images.insert(
        "observation.images.wrist".to_string(),
        (
            f.get("image.wrist"),
            Some(f.get("image_mask.wrist").to_kind(Kind::Bool)),
        ),
    );
    RawObs {
        images,
        state: Some(f.get("state")),
        tasks: Some(f.tasks()),
        tokens: None,
    }
}

/// Checks the Rust model on the LeRobot directory and fixture in `dir` at every intermediate.
fn check_all(dir: &Path) {
    let f = Fixture::load(dir);
    let lr = dir.join("lerobot");
    let b = build(&lr);
    let m = &b.model;

    // Preprocessing: images, masks, tokens, normalised state.
    let procs = Processors::from_dir(&lr).unwrap();
    let inp = procs.prepare(&raw_obs(&f)).unwrap();
    close("image 0", &inp.images[0], &f.get("in.image.0"), TOL);
    close("image 1", &inp.images[1], &f.get("in.image.1"), TOL);
    for i in 0..2 {
        let want = f.get(&format!("in.image_mask.{i}")).to_kind(Kind::Bool);
        assert!(inp.image_masks[i].equal(&want), "image mask {i}");
    }
    assert!(inp.lang_tokens.equal(&f.get("in.lang_tokens")), "token ids");
    assert!(
        inp.lang_masks
            .equal(&f.get("in.lang_masks").to_kind(Kind::Bool)),
        "token mask"
    );
    close("state", &inp.state, &f.get("in.state"), TOL);

    // The model on LeRobot's own preprocessed inputs.
    let inp = f.inputs();
    let img0 = inp.images[0].shallow_clone();
    close(
        "vision",
        &m.vision.forward(&img0).unwrap(),
        &f.get("vision.0"),
        TOL,
    );
    close(
        "connector",
        &m.embed_image(&img0).unwrap(),
        &f.get("connector.0"),
        TOL,
    );
    let pre = m.embed_prefix(&inp).unwrap();
    close("prefix embeddings", &pre.embs, &f.get("prefix.embs"), TOL);
    assert!(
        pre.pad_masks
            .equal(&f.get("prefix.pad_masks").to_kind(Kind::Bool)),
        "pad masks"
    );
    assert!(
        pre.att_masks
            .equal(&f.get("prefix.att_masks").to_kind(Kind::Bool)),
        "att masks"
    );
    let cache = m.encode_embedded(&pre).unwrap();
    let last = cache.keys.len() - 1;
    for i in [0, last] {
        close(
            &format!("layer {i} K"),
            &cache.keys[i],
            &f.get(&format!("cache.{i}.k")),
            TOL,
        );
        close(
            &format!("layer {i} V"),
            &cache.values[i],
            &f.get(&format!("cache.{i}.v")),
            TOL,
        );
    }
    // Pooled prefix = LeRobot's final-norm prefix output averaged over valid tokens.
    let valid = pre.pad_masks.to_kind(Kind::Float).unsqueeze(-1);
    let pooled = (f.get("prefix.out") * &valid).sum_dim_intlist(1, false, Kind::Float)
        / valid.sum_dim_intlist(1, false, Kind::Float);
    close("pooled prefix", &cache.pooled, &pooled, TOL);

    // The Euler trajectory and the chunk.
    let traj = sample_ode(m, &cache, &f.get("noise"), b.cfg.num_steps).unwrap();
    close("trajectory x", &traj.xs, &f.get("traj.x"), TOL);
    close("trajectory v", &traj.vs, &f.get("traj.v"), TOL);
    let chunk = m.sample_actions(&inp, &f.get("noise")).unwrap().actions();
    close("sample_actions", &chunk, &f.get("actions"), TOL);
    let raw = procs.unnormalize_actions(&chunk).unwrap();
    close(
        "unnormalised actions",
        &raw,
        &f.get("actions.unnormalized"),
        TOL,
    );

    // v at a given (x_t, t), against LeRobot's cached and cache-less paths.
    let v = m
        .velocity(&f.get("vel.x_t"), &f.get("vel.t"), &cache)
        .unwrap();
    close("v (cache)", &v.v, &f.get("vel.v_cache"), TOL);
    close("v (no cache)", &v.v, &f.get("vel.v_nocache"), TOL);

    // The flow-matching loss.
    let losses = m
        .bc_losses(
            &inp,
            &f.get("bc.actions"),
            &f.get("bc.noise"),
            &f.get("bc.time"),
        )
        .unwrap();
    // The losses reach 34, where 1e-5 is under 3 ulps of f32: bound them relative to their size
    // (measured 9.5e-6 on an AMD EPYC against the fixture made on a Xeon).
    let want = f.get("bc.losses");
    let scale = want.abs().max().double_value(&[]).max(1.0);
    close("bc losses", &losses, &want, TOL * scale);
}

#[test]
fn committed_fixture_matches_lerobot_at_every_intermediate() {
    check_all(&fixture_dir());
}

#[test]
fn the_fixture_exercises_padding_truncation_and_masks() {
    let f = Fixture::load(&fixture_dir());
    let mask = f.get("in.lang_masks");
    // Row 0 is padded, row 1 truncated at tokenizer_max_length (its "\n" is cut).
    assert!(mask.int64_value(&[0, 9]) == 0 && mask.int64_value(&[1, 9]) == 1);
    assert_eq!(f.get("in.image_mask.1").int64_value(&[1]), 0);
    // The suffix sees no padded prefix token; the prefix never sees the state from earlier rows.
    let pad = f.get("prefix.pad_masks").to_kind(Kind::Bool);
    let att = f.get("prefix.att_masks").to_kind(Kind::Bool);
    let m2 = make_att_2d_masks(&pad, &att);
    let p = pad.size()[1];
    let m2 = m2.to_kind(Kind::Int64);
    assert_eq!(
        m2.int64_value(&[0, 0, p - 1]),
        0,
        "an image token must not see the state token"
    );
    assert_eq!(
        m2.int64_value(&[0, p - 1, 0]),
        1,
        "the state token sees the image tokens"
    );
    // Velocities are O(1), so 1e-5 is a real bound.
    let v = f.get("traj.v").abs().max().double_value(&[]);
    assert!(v > 0.5, "max |v| = {v}");
}

#[test]
fn tokenizer_appends_newline_and_pads_right() {
    let procs = Processors::from_dir(&fixture_dir().join("lerobot")).unwrap();
    let tok = procs.tokenizer.as_ref().unwrap();
    let (a, ma) = tok.encode(&["open the drawer".into()], 10, true).unwrap();
    let (b, _) = tok.encode(&["open the drawer\n".into()], 10, true).unwrap();
    assert!(a.equal(&b), "\"\\n\" appended once");
    assert_eq!(ma.to_kind(Kind::Int64).sum(Kind::Int64).int64_value(&[]), 4);
    assert_eq!(a.size(), [1, 10]);
    let (c, _) = tok.encode(&["open the drawer".into()], 10, false).unwrap();
    assert_eq!(c.size(), [1, 4], "longest padding of one row pads nothing");
}

#[test]
fn regenerated_fixture_matches() {
    let Some(py) = lerobot_python() else {
        eprintln!(
            "\n*** SKIPPED regenerated_fixture_matches: .venv-lerobot is absent \
             (make it with scripts/setup-lerobot.sh); the committed fixture was tested. ***\n"
        );
        return;
    };
    let out = tempfile::tempdir().unwrap();
    let script = common::repo_root().join("scripts/lerobot/make_fixture.py");
    let status = std::process::Command::new(py)
        .arg(&script)
        .arg("--out")
        .arg(out.path())
        .status()
        .unwrap();
    assert!(status.success(), "make_fixture.py failed");
    let new = Fixture::load(out.path());
    let old = Fixture::load(&fixture_dir());
    let mut names: Vec<&String> = old.t.keys().collect();
    names.sort();
    assert_eq!(new.t.len(), old.t.len(), "fixture tensor sets differ");
    // The committed fixture need not come from this machine's torch build: kernels that sum
    // in another order move the last bits (measured: 9.5e-6 on losses of 34, 2.9e-6 on
    // velocities of 3.8 — a few ulps), so the bound is 1e-6 of each tensor's scale.
    for n in names {
        let want = old.get(n);
        let scale = want
            .to_kind(Kind::Double)
            .abs()
            .max()
            .double_value(&[])
            .max(1.0);
        close(
            &format!("regenerated {n}"),
            &new.get(n),
            &want,
            1e-6 * scale,
        );
    }
    check_all(out.path());
}

#[test]
fn velocity_is_causal_over_the_chunk() {
    // Changing the last action token must not change v at earlier tokens (the 50 action tokens
    // are causal among themselves).
    let f = Fixture::load(&fixture_dir());
    let b = build(&fixture_dir().join("lerobot"));
    let cache = b.model.encode_prefix(&f.inputs()).unwrap();
    let x = f.get("vel.x_t");
    let t = f.get("vel.t");
    let v0 = b.model.velocity(&x, &t, &cache).unwrap().v;
    let x2 = x.copy();
    let c = x.size()[1];
    let _ = x2.narrow(1, c - 1, 1).fill_(3.0);
    let v1 = b.model.velocity(&x2, &t, &cache).unwrap().v;
    close(
        "earlier tokens",
        &v1.narrow(1, 0, c - 1),
        &v0.narrow(1, 0, c - 1),
        1e-7,
    );
    assert!(common::max_abs(&v1, &v0) > 1e-3);
}
