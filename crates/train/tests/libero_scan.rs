//! A canonical scan of a tiny random policy on one LIBERO-10 task through the real worker
//! (`.venv-libero`, `scripts/setup-libero.sh`; never skipped): two episodes, state only, a
//! short horizon, and the record written and read back by the instruments' own reader; and the
//! same scan of a tiny random SmolVLA that reads one 32×32 LIBERO camera and the instruction.

use measure::scan::ScanKind;
use policy::optim::Precision;
use train::model::PolicyModel;
use train::scan::{scan, ScanRequest};

fn libero_python() -> std::path::PathBuf {
    let p = std::env::var_os("FLOWGATE_LIBERO_PYTHON")
        .filter(|p| !p.is_empty())
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| {
            std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("../../.venv-libero/bin/python")
        });
    assert!(
        p.exists(),
        "this test needs the LIBERO venv's Python at {} (run scripts/setup-libero.sh or set \
         FLOWGATE_LIBERO_PYTHON)",
        p.display()
    );
    p
}

fn request<'a>(bytes: &'a [u8], horizon: usize) -> ScanRequest<'a> {
    ScanRequest {
        model_bytes: bytes,
        model_label: "tiny random policy",
        precision: Precision::Fp32,
        protocol: measure::scan::Protocol {
            episodes_per_task: 2,
            horizon,
            sigma_eval: 0.25,
            scan_seed: 20_260_001,
            noise_seed: 1,
        },
        envs: 2,
        threads: 1,
        instrument: String::new(),
        kind: ScanKind::Canonical,
        run: "libero-test".into(),
        arm: "bc".into(),
        seed: 0,
        iteration: 0,
        weights_sha256: String::new(),
        progress: false,
    }
}

/// The SmolVLA policy on LIBERO: its camera frames come through the worker bridge
/// (`observe_images`) into the policy's observation, so a policy of the VLA class scans a
/// LIBERO task as the MLP does; the record reads back, one outcome per fixed identity. (SmolVLA
/// refuses an observation without frames, "all image features are missing", so the scan
/// completing is the frames' arrival.)
#[test]
fn a_tiny_smolvla_scans_one_libero_task_from_its_camera() {
    let python = libero_python().display().to_string();
    let sets: Vec<String> = [
        "policy.kind=smolvla",
        "policy.smolvla.preset=tiny",
        "policy.block_rows=2",
        "suite.name=libero-10",
        "suite.libero.tasks=[7]",
        "suite.libero.cameras=[\"agentview\"]",
        "suite.libero.image_size=[32, 32]",
        "suite.bridge.horizon=12",
        "suite.bridge.workers=2",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([format!("suite.bridge.python={python:?}")])
    .collect();
    let cfg = train::Config::resolve(None, &sets).unwrap();
    let suite = train::suites::build_suite(&cfg.suite).unwrap();
    let spec = suite.spec().clone();
    assert_eq!(spec.cameras.len(), 1, "one camera: {:?}", spec.cameras);
    let agent = train::agent::Agent::new(&cfg, &spec, Precision::Fp32, 3).unwrap();
    assert_eq!(agent.kind(), train::config::PolicyKind::Smolvla);
    let bytes = agent.to_bytes(&[]).unwrap();
    let record = scan(suite.as_ref(), &request(&bytes, 12)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("iter_000000.json");
    train::rundir::write_scan(&path, &record).unwrap();
    let back = measure::input::json::read_scan_record(&path).unwrap();
    assert_eq!(back.suite, "libero-10");
    let t = &back.tasks[0];
    assert_eq!((t.name.as_str(), t.episodes), ("soup-cheese-basket", 2));
    let eps: Vec<u64> = t.outcomes.iter().map(|o| o.episode).collect();
    assert_eq!(eps, vec![0, 1]);
    assert!(t.outcomes.iter().all(|o| o.steps == 12 && !o.failed));
}

#[test]
fn a_two_episode_canonical_scan_on_one_libero_task_is_a_valid_record() {
    let mut cfg = train::config::SuiteConfig {
        name: "libero-10".into(),
        ..Default::default()
    };
    cfg.bridge.python = libero_python().display().to_string();
    cfg.bridge.horizon = 30;
    cfg.bridge.workers = 2;
    cfg.libero.tasks = vec![7];
    cfg.libero.cameras.clear();
    let suite = train::suites::build_suite(&cfg).unwrap();
    let spec = suite.spec().clone();
    assert_eq!((spec.obs_dim, spec.act_dim, spec.horizon), (40, 7, 30));
    let pc = policy::PolicyConfig {
        obs_dim: spec.obs_dim,
        act_dim: spec.act_dim,
        pad_dim: spec.act_dim,
        hidden: 32,
        depth: 1,
        prefix_dim: 16,
        value_hidden: vec![16],
        ..Default::default()
    };
    let bytes = PolicyModel::new(&pc, Precision::Fp32, 3)
        .unwrap()
        .to_bytes(&[])
        .unwrap();
    let record = scan(suite.as_ref(), &request(&bytes, 30)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("iter_000000.json");
    train::rundir::write_scan(&path, &record).unwrap();
    let back = measure::input::json::read_scan_record(&path).unwrap();
    assert_eq!(back.suite, "libero-10");
    assert_eq!(back.tasks.len(), 1);
    let t = &back.tasks[0];
    assert_eq!(t.name, "soup-cheese-basket");
    assert_eq!(
        t.instruction,
        "put both the alphabet soup and the cream cheese box in the basket"
    );
    assert_eq!(t.episodes, 2);
    let eps: Vec<u64> = t.outcomes.iter().map(|o| o.episode).collect();
    assert_eq!(eps, vec![0, 1]);
    // A random policy does not put two objects in a basket in 30 steps.
    assert!(t
        .outcomes
        .iter()
        .all(|o| !o.success && o.steps == 30 && !o.failed));
    assert_eq!(t.successes, 0);
}
