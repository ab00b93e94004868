//! Scoring the same weights with a different number of parallel environments or threads gives
//! the same per-episode outcomes — down to the bits of each episode's final observation — and a
//! repeat scan changes only the noise.

use measure::scan::ScanKind;
use policy::optim::Precision;
use train::model::PolicyModel;
use train::scan::{scan, ScanRequest};

fn request<'a>(bytes: &'a [u8], envs: usize, threads: usize, noise_seed: u64) -> ScanRequest<'a> {
    ScanRequest {
        model_bytes: bytes,
        model_label: "test model",
        precision: Precision::Fp32,
        protocol: measure::scan::Protocol {
            episodes_per_task: 3,
            horizon: 120,
            sigma_eval: 0.25,
            scan_seed: 11,
            noise_seed,
        },
        envs,
        threads,
        instrument: String::new(),
        kind: ScanKind::Canonical,
        run: "t".into(),
        arm: "F".into(),
        seed: 0,
        iteration: 0,
        weights_sha256: String::new(),
        progress: false,
    }
}

#[test]
fn outcomes_do_not_depend_on_envs_or_threads() {
    let suite = envs::builtin::BuiltinSuite::new(envs::builtin::BuiltinConfig {
        horizon: 120,
        ..Default::default()
    })
    .unwrap();
    let spec = envs::Suite::spec(&suite).clone();
    let pc = policy::PolicyConfig {
        obs_dim: spec.obs_dim,
        act_dim: spec.act_dim,
        hidden: 64,
        depth: 2,
        prefix_dim: 32,
        value_hidden: vec![32, 16],
        ..Default::default()
    };
    let model = PolicyModel::new(&pc, Precision::Fp32, 9).unwrap();
    let bytes = model.to_bytes(&[]).unwrap();
    let outcomes = |envs, threads, noise| {
        let r = scan(&suite, &request(&bytes, envs, threads, noise)).unwrap();
        assert_eq!(r.tasks.len(), spec.tasks.len());
        r.tasks.into_iter().map(|t| t.outcomes).collect::<Vec<_>>()
    };
    let reference = outcomes(8, 1, 1);
    assert!(reference
        .iter()
        .flatten()
        .all(|o| !o.final_obs_digest.is_empty()));
    for (envs, threads) in [(1, 1), (3, 2), (16, 2), (24, 1)] {
        assert_eq!(
            outcomes(envs, threads, 1),
            reference,
            "envs={envs} threads={threads}"
        );
    }
    // A repeat scan (another noise seed) starts from the same states but samples other noise.
    let repeat = outcomes(8, 2, 2);
    assert_ne!(repeat, reference);
}
