//! Issue 12 item 6: a model file that holds a tensor the policy does not have, or a policy tensor
//! of an integer type, was read anyway (the extra tensor ignored, the integers cast to floats).
//! Both are refused naming the file and the tensor; the arm's `controller.*` tensors and a float
//! tensor of the other precision still load.

use std::collections::BTreeMap;

use policy::optim::Precision;
use policy::weights;
use tch::{Kind, Tensor};
use train::model::PolicyModel;

mod common;

/// The CI-sized policy on 4-long observations and 2-dimensional actions.
fn model() -> PolicyModel {
    let mut cfg = common::tiny(&[]).policy;
    (cfg.obs_dim, cfg.act_dim) = (4, 2);
    PolicyModel::new(&cfg, Precision::Fp32, 1).unwrap()
}

/// The model's file with `edit` applied to its named tensors.
fn edited(m: &PolicyModel, edit: impl FnOnce(&mut Vec<(String, Tensor)>)) -> Vec<u8> {
    let (mut named, meta): (_, BTreeMap<String, String>) =
        weights::deserialize(&m.to_bytes(&[]).unwrap(), "mem").unwrap();
    edit(&mut named);
    named.sort_by(|a, b| a.0.cmp(&b.0));
    weights::serialize(&named, &meta).unwrap()
}

fn refusal(bytes: &[u8]) -> String {
    match PolicyModel::from_bytes(bytes, "m.safetensors", None) {
        Ok(_) => panic!("the model file was accepted"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn an_extra_tensor_in_a_model_file_is_refused() {
    let m = model();
    for name in ["trunk.l9.weight", "bogus"] {
        let bytes = edited(&m, |n| {
            n.push((
                name.into(),
                Tensor::zeros([3], (Kind::Float, tch::Device::Cpu)),
            ))
        });
        let e = refusal(&bytes);
        assert!(e.contains("m.safetensors") && e.contains(name), "{e}");
    }
    // The arm's tensors are not the policy's to refuse.
    let bytes = edited(&m, |n| {
        n.push((
            "controller.rnd.l0.weight".into(),
            Tensor::zeros([3], (Kind::Float, tch::Device::Cpu)),
        ))
    });
    let (_, extra) = PolicyModel::from_bytes(&bytes, "m.safetensors", None).unwrap();
    assert_eq!(extra.len(), 1);
}

#[test]
fn an_int64_tensor_in_a_model_file_is_refused_not_cast() {
    let m = model();
    let victim = m.named()[0].0.clone();
    let bytes = edited(&m, |n| {
        let t = n.iter_mut().find(|(k, _)| *k == victim).unwrap();
        t.1 = t.1.to_kind(Kind::Int64);
    });
    let e = refusal(&bytes);
    assert!(
        e.contains("m.safetensors") && e.contains(&victim) && e.contains("Int64"),
        "{e}"
    );
    // A float file read at another precision is still cast.
    let bytes = edited(&m, |n| {
        for t in n.iter_mut() {
            t.1 = t.1.to_kind(Kind::BFloat16);
        }
    });
    PolicyModel::from_bytes(&bytes, "m.safetensors", Some(Precision::Fp32)).unwrap();
}

/// The metadata's policy configuration sizes the model built to receive the file's tensors: a
/// forged one (an instruction table of 10^9 × 32) asked for 128 GB before any tensor was
/// compared. It is refused first, from the file's own size.
#[test]
fn a_model_file_whose_metadata_asks_for_a_huge_policy_is_refused_before_building_it() {
    let m = model();
    let (named, mut meta): (_, BTreeMap<String, String>) =
        weights::deserialize(&m.to_bytes(&[]).unwrap(), "mem").unwrap();
    let mut cfg: serde_json::Value = serde_json::from_str(&meta["flowgate.policy"]).unwrap();
    cfg["instr_vocab"] = 1_000_000_000.into();
    meta.insert("flowgate.policy".into(), cfg.to_string());
    let bytes = weights::serialize(&named, &meta).unwrap();
    let t0 = std::time::Instant::now();
    let e = refusal(&bytes);
    assert!(
        e.contains("m.safetensors") && e.contains("flowgate.policy") && e.contains("weights"),
        "{e}"
    );
    assert!(t0.elapsed().as_secs() < 10, "{:?}", t0.elapsed());
}
