//! No gradient or update of arm K's own networks reaches the policy or the PPO critic, through
//! the whole trainer: one outer iteration with the controller's per-iteration update (RND
//! predictor steps, ensemble epochs) and one without it leave the policy and the critic
//! bit-identical, while the controller's own tensors differ.

use std::path::Path;

use train::trainer::Trainer;
use train::Config;

mod common;

fn tiny(extra: &[&str]) -> Config {
    let mut sets = vec![
        "scan.episodes_per_task=1",
        "run.iterations=1",
        "run.scan_every=1",
        "arm.kind=K",
    ];
    sets.extend_from_slice(extra);
    common::tiny(&sets)
}

fn one_iteration(cfg: Config, pre: &Path, run: &Path) {
    Trainer::start(cfg, pre, run, false).unwrap().run().unwrap();
}

#[test]
fn controller_update_leaves_policy_and_critic_bit_identical() {
    let dir = tempfile::tempdir().unwrap();
    let pre = dir.path().join("bc");
    train::pretrain::pretrain(&tiny(&[]), &pre, false).unwrap();
    let with = dir.path().join("with");
    let without = dir.path().join("without");
    one_iteration(tiny(&[]), &pre, &with);
    one_iteration(
        tiny(&[
            "arm.controller.predictor_steps=0",
            "arm.controller.ensemble_epochs=0",
        ]),
        &pre,
        &without,
    );
    let d = ckpt::diff_files(
        &with.join("ckpt/iter_000001/model.safetensors"),
        &without.join("ckpt/iter_000001/model.safetensors"),
        &ckpt::DiffOptions::default(),
    )
    .unwrap();
    let mut controller_moved = 0;
    for t in &d.tensors {
        if t.name.starts_with("controller.") {
            controller_moved += t.elements - t.identical_elements;
        } else {
            assert_eq!(
                t.identical_elements, t.elements,
                "{} ({}) differs with and without the controller's update",
                t.name, t.group
            );
        }
    }
    assert!(
        d.tensors.iter().any(|t| t.name.starts_with("value.")),
        "the critic is in the model file"
    );
    // The PPO update did move the policy and the critic, so their equality is not vacuous.
    let moved = ckpt::diff_files(
        &with.join("ckpt/iter_000000/model.safetensors"),
        &with.join("ckpt/iter_000001/model.safetensors"),
        &ckpt::DiffOptions::default(),
    )
    .unwrap();
    for g in ["trunk", "value"] {
        let s = moved.groups.iter().find(|s| s.name == g).unwrap();
        assert!(
            s.identical_elements < s.elements,
            "{g} did not move in the PPO update"
        );
    }
    assert!(
        controller_moved > 0,
        "the controller's update changed none of its own tensors: the comparison proves nothing"
    );
}
