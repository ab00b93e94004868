//! SmolVLA (the `tiny` preset) through the whole trainer on the built-in suite with its two
//! camera frames (32×32): `pretrain` (demonstrations with frames → behaviour cloning → the tare
//! scan), `train` (collect → GAE → PPO → record → checkpoint/scan) with the first epoch's ratio
//! exactly 1, and a run stopped after iteration 1 and resumed ending bit-identical to the run
//! done in one go.

use std::path::Path;
use std::time::Instant;

use train::agent::Agent;
use train::config::PolicyKind;
use train::trainer::Trainer;
use train::Config;

fn cfg(extra: &[&str]) -> Config {
    let sets: Vec<String> = [
        "policy.kind=smolvla",
        "policy.smolvla.preset=tiny",
        "policy.block_rows=4",
        "policy.value_hidden=[32, 16]",
        "suite.builtin.image_size=[32, 32]",
        "bc.demos_per_task=1",
        "bc.epochs=1",
        "bc.batch_size=256",
        "scan.episodes_per_task=1",
        "scan.envs=8",
        "scan.threads=2",
        "rollout.slots_per_task=1",
        "rollout.steps=2",
        "rollout.accumulation=1",
        "ppo.epochs=2",
        "ppo.micro_batch=16",
        "run.iterations=2",
        "run.scan_every=2",
        "run.checkpoint_every=1",
    ]
    .iter()
    .chain(extra)
    .map(|s| s.to_string())
    .collect();
    Config::resolve(None, &sets).unwrap()
}

fn read(run: &Path, rel: &str) -> Vec<u8> {
    std::fs::read(run.join(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

fn log_lines(run: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join("log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v.as_object_mut().unwrap().remove("seconds");
            v
        })
        .collect()
}

fn scan_outcomes(run: &Path, it: u64) -> serde_json::Value {
    let rec = train::rundir::read_scan(&train::rundir::scan_path(run, it)).unwrap();
    serde_json::to_value(&rec.tasks).unwrap()
}

#[test]
fn tiny_smolvla_pretrains_scans_trains_and_resumes_bit_exactly() {
    let start = Instant::now();
    let dir = tempfile::tempdir().unwrap();
    let cfg = cfg(&[]);
    let pre = dir.path().join("bc");
    let out = train::pretrain::pretrain(&cfg, &pre, false).unwrap();
    let bc_done = start.elapsed().as_secs_f64();
    assert!(out.bc.samples > 0 && out.bc.loss.iter().all(|l| l.is_finite()));
    assert_eq!(
        out.bc.optimizer_steps as usize,
        out.bc.samples.div_ceil(256)
    );

    // The tare: a canonical scan of the tiny SmolVLA, every task with its episode.
    let tare = &out.tare;
    assert_eq!(tare.tasks.len(), 8);
    assert!(tare
        .tasks
        .iter()
        .all(|t| t.episodes == 1 && t.outcomes.len() == 1));
    assert_eq!(tare.instrument.block_rows, 4);
    assert_eq!(
        scan_outcomes(&pre, 0),
        serde_json::to_value(&tare.tasks).unwrap()
    );

    // The model file is SmolVLA's: LeRobot's names, PEFT's adapters, the demonstrations' state
    // statistics; it reads back with every tensor.
    let file = ckpt::checkpoint_dir(&pre, 0).join(ckpt::MODEL_FILE);
    let bytes = std::fs::read(&file).unwrap();
    let (agent, extra) = Agent::from_bytes(&bytes, "tare model", None).unwrap();
    assert!(extra.is_empty());
    assert_eq!(agent.kind(), PolicyKind::Smolvla);
    let Agent::Vla(m) = &agent else {
        unreachable!()
    };
    let names: Vec<String> = m.vs.variables().into_keys().collect();
    for want in [
        "model.state_proj.weight",
        "model.vlm_with_expert.lm_expert.layers.1.self_attn.q_proj.weight",
        "model.vlm_with_expert.vlm.model.text_model.layers.0.self_attn.q_proj.lora_A.weight",
        "value.",
        "noise.",
    ] {
        assert!(
            names
                .iter()
                .any(|n| n.starts_with(want.trim_end_matches(".weight"))),
            "{want} not among {} variables",
            names.len()
        );
    }
    assert!(
        m.policy.normalizer.is_some(),
        "the state statistics came back"
    );
    assert_eq!(
        agent.to_bytes(&[]).unwrap(),
        bytes,
        "the file round-trips bit for bit"
    );

    // Train in one go: two iterations.
    let a = dir.path().join("a");
    let t = Instant::now();
    Trainer::start(cfg.clone(), &pre, &a, false)
        .unwrap()
        .run()
        .unwrap();
    let train_done = t.elapsed().as_secs_f64();
    let logs = log_lines(&a);
    assert_eq!(logs.len(), 2);
    for l in &logs {
        // π_old is the first epoch's forward: the ratio there is exactly 1.
        assert_eq!(l["ratio_first"], 1.0, "{l}");
        assert_eq!(l["ratio_first_max_dev"], 0.0, "{l}");
        assert_eq!(l["optimizer_steps"], 2);
        assert_eq!(l["samples"], 8 * 2);
        assert!(l["policy_loss"].as_f64().unwrap().is_finite());
    }
    let info = train::rundir::read_info(&a).unwrap();
    assert_eq!(info.about["policy_kind"], "smolvla");
    let groups = info.about["trainable"].as_object().unwrap();
    for g in ["expert", "lora", "value", "noise"] {
        assert!(groups[g].as_i64().unwrap() > 0, "group {g}: {groups:?}");
    }
    assert!(
        !groups.contains_key("vlm"),
        "LeRobot's defaults freeze the VLM"
    );
    // The two iterations moved the weights.
    assert_ne!(
        read(&a, "ckpt/iter_000002/model.safetensors"),
        read(&pre, "ckpt/iter_000000/model.safetensors")
    );

    export_is_the_merged_model(&a, &cfg, &dir.path().join("lerobot"));

    // Stopped after iteration 1, resumed: the same bits.
    let b = dir.path().join("b");
    let mut tb = Trainer::start(cfg.clone(), &pre, &b, false).unwrap();
    tb.run_until(1).unwrap();
    drop(tb);
    let mut r = Trainer::resume(&b, false).unwrap();
    assert_eq!(r.iteration(), 1);
    r.run().unwrap();
    for rel in [
        "ckpt/iter_000001/model.safetensors",
        "ckpt/iter_000002/model.safetensors",
        "ckpt/iter_000002/train_state.safetensors",
    ] {
        assert!(read(&a, rel) == read(&b, rel), "{rel} differs after resume");
    }
    assert_eq!(scan_outcomes(&a, 2), scan_outcomes(&b, 2));
    assert_eq!(log_lines(&a), log_lines(&b));
    eprintln!(
        "tiny SmolVLA: pretrain {bc_done:.1} s ({} samples), 2 iterations {train_done:.1} s, \
         total {:.1} s",
        out.bc.samples,
        start.elapsed().as_secs_f64()
    );
}

/// The trained checkpoint written as a LeRobot directory (LoRA merged into the projections)
/// loads by LeRobot's names into a bare `SmolVla` whose prefix cache and velocity equal those of
/// the policy with its adapters.
fn export_is_the_merged_model(run: &Path, cfg: &Config, out: &Path) {
    use tch::{Device, Kind, Tensor};
    tch::manual_seed(0);
    let bytes = read(run, "ckpt/iter_000002/model.safetensors");
    let (agent, _) = Agent::from_bytes(&bytes, "iter 2", None).unwrap();
    let Agent::Vla(m) = agent else { unreachable!() };
    let moved: f64 =
        m.vs.variables()
            .iter()
            .filter(|(n, _)| n.contains("lora_B"))
            .map(|(_, t)| t.abs().sum(Kind::Double).double_value(&[]))
            .sum();
    assert!(
        moved > 0.0,
        "PPO left every LoRA B at zero: the check would prove nothing"
    );
    let suite = train::suites::build_suite(&cfg.suite).unwrap();
    // An export that fails part-way (a folder where a file must go) leaves no weights and no
    // staging folder behind; the next export then replaces what the failed one moved.
    std::fs::create_dir_all(out.join("vlm_config.json")).unwrap();
    let e = train::vla::export::export_lerobot(&m, suite.spec(), out).unwrap_err();
    assert!(e.to_string().contains("vlm_config.json"), "{e:#}");
    let left: Vec<String> = std::fs::read_dir(out)
        .unwrap()
        .map(|f| f.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        !left
            .iter()
            .any(|n| n == "model.safetensors" || n.starts_with(".export")),
        "{left:?}"
    );
    std::fs::remove_dir(out.join("vlm_config.json")).unwrap();
    let files = train::vla::export::export_lerobot(&m, suite.spec(), out).unwrap();
    assert!(
        files.contains(&"model.safetensors".to_string()),
        "{files:?}"
    );
    let (mcfg, io) = smolvla::checkpoint::read_config(out).unwrap();
    assert_eq!(io.cameras.len(), 2);
    assert_eq!((io.state_dim, io.action_dim), (32, 3));
    let vs = tch::nn::VarStore::new(Device::Cpu);
    let bare = smolvla::SmolVla::new(&vs.root(), &mcfg, smolvla::Init::Zeros).unwrap();
    smolvla::checkpoint::load_weights(&vs, &mcfg, &out.join("model.safetensors")).unwrap();
    let b = 2i64;
    let instr: Vec<String> = suite.spec().tasks[..2]
        .iter()
        .map(|t| t.instruction.clone())
        .collect();
    let obs = policy::Observation {
        state: Tensor::randn([b, 32], (Kind::Float, Device::Cpu)),
        instr: None,
        images: (0..2)
            .map(|_| Tensor::rand([b, 3, 32, 32], (Kind::Float, Device::Cpu)))
            .collect(),
        image_masks: Vec::new(),
        tokens: Some(m.tokens(&instr).unwrap()),
    };
    let inp = m.policy.prepare(&obs).unwrap();
    let (ca, cb) = (
        m.policy.model.encode_prefix(&inp).unwrap(),
        bare.encode_prefix(&inp).unwrap(),
    );
    let diff = |x: &Tensor, y: &Tensor| (x - y).abs().max().double_value(&[]);
    for (ka, kb) in ca.keys.iter().zip(&cb.keys) {
        assert!(diff(ka, kb) < 1e-5, "K differs by {}", diff(ka, kb));
    }
    let x = Tensor::randn([b, 50, 32], (Kind::Float, Device::Cpu));
    let t = Tensor::from_slice(&[0.3f32, 0.8]);
    let va = m.policy.model.velocity(&x, &t, &ca).unwrap().v;
    let vb = bare.velocity(&x, &t, &cb).unwrap().v;
    assert!(diff(&va, &vb) < 1e-5, "v differs by {}", diff(&va, &vb));
    lerobot_runs_the_export(out, &m, &instr);
}

/// The exported directory through `flowgate policy sample`'s code (`smolvla::sample::run` on
/// `Loaded::from_dir`: the written processors and tokenizer) and, where `.venv-lerobot`
/// exists, through LeRobot 0.6.1's own `from_pretrained`, processors and `sample_actions`
/// (scripts/lerobot/check_export.py) on the same raw inputs and noise: the same tokens as the
/// trainer's, the same chunk within 1e-4 (fp32).
fn lerobot_runs_the_export(dir: &Path, m: &train::vla::VlaModel, instr: &[String]) {
    use std::collections::{BTreeMap, HashMap};
    use tch::{Device, Kind, Tensor};
    let b = instr.len() as i64;
    let f = (Kind::Float, Device::Cpu);
    let mut named = vec![
        ("state".to_string(), Tensor::randn([b, 32], f) * 3.0),
        ("noise".to_string(), Tensor::randn([b, 50, 32], f)),
    ];
    for c in &m.cameras {
        named.push((format!("image.{c}"), Tensor::rand([b, 3, 32, 32], f)));
    }
    let meta = BTreeMap::from([("tasks".to_string(), serde_json::to_string(instr).unwrap())]);
    let inputs = dir.join("inputs.safetensors");
    std::fs::write(&inputs, policy::weights::serialize(&named, &meta).unwrap()).unwrap();

    let loaded = smolvla::pipeline::Loaded::from_dir(dir, Device::Cpu, Kind::Float).unwrap();
    let t: HashMap<String, Tensor> = named.into_iter().collect();
    let ours: HashMap<String, Tensor> = smolvla::sample::run(&loaded, &t, &meta)
        .unwrap()
        .into_iter()
        .collect();
    let (ids, mask) = m.tokens(instr).unwrap();
    assert!(
        ours["in.lang_tokens"].equal(&ids)
            && ours["in.lang_masks"].equal(&mask.to_kind(Kind::Uint8)),
        "the exported tokenizer does not give the trainer's hashed ids"
    );
    let Some(py) = smolvla_lerobot_python() else {
        eprintln!(
            "\n*** SKIPPED the LeRobot run of the exported directory: .venv-lerobot is absent \
             (scripts/setup-lerobot.sh); flowgate's own load of it was checked. ***\n"
        );
        return;
    };
    let script =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/lerobot/check_export.py");
    let theirs_file = dir.join("lerobot_out.safetensors");
    let status = std::process::Command::new(py)
        .arg(&script)
        .args(["--dir".as_ref(), dir.as_os_str()])
        .args(["--inputs".as_ref(), inputs.as_os_str()])
        .args(["--out".as_ref(), theirs_file.as_os_str()])
        .status()
        .unwrap();
    assert!(
        status.success(),
        "LeRobot could not run the exported directory"
    );
    let (theirs, _) =
        policy::weights::deserialize(&std::fs::read(&theirs_file).unwrap(), "lerobot").unwrap();
    assert!(theirs.len() >= 8, "{} tensors", theirs.len());
    let scale = ours["actions"].abs().max().double_value(&[]);
    assert!(
        scale > 0.1,
        "a chunk of max |a| = {scale} would prove little"
    );
    for (name, want) in &theirs {
        let got = &ours[name];
        let d = (got.to_kind(Kind::Double) - want.to_kind(Kind::Double))
            .abs()
            .max()
            .double_value(&[]);
        eprintln!("export vs LeRobot {name}: max abs diff {d:.3e}");
        assert!(d <= 1e-4, "{name}: flowgate and LeRobot differ by {d:e}");
    }
}

fn smolvla_lerobot_python() -> Option<std::path::PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv-lerobot/bin/python");
    p.exists().then_some(p)
}

#[test]
fn a_run_refuses_a_pretrained_policy_of_the_other_class() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = cfg(&["bc.demos_per_task=1", "scan.episodes_per_task=1"]);
    let mut mlp = cfg.clone();
    mlp.policy.kind = PolicyKind::Mlp;
    mlp.policy.hidden = 32;
    mlp.policy.depth = 2;
    let pre = dir.path().join("mlp");
    train::pretrain::pretrain(&mlp, &pre, false).unwrap();
    let e = Trainer::start(cfg, &pre, &dir.path().join("run"), false)
        .err()
        .expect("a SmolVLA run from an MLP checkpoint")
        .to_string();
    assert!(e.contains("policy.kind"), "{e}");
}

#[test]
fn smolvla_refuses_a_dataset_without_frames_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = cfg(&["bc.dataset=some.npz"]);
    let e = train::pretrain::pretrain(&cfg, &dir.path().join("bc"), false)
        .err()
        .expect("no frames in a dataset")
        .to_string();
    assert!(e.contains("bc.dataset"), "{e}");
}

/// The committed LeRobot fixture directory re-declared for the built-in suite (state 32,
/// action 3, its two cameras), with known statistics: state mean 0 / std 2, action mean 0.1 /
/// std 0.5.
fn lerobot_dir_for_builtin(dir: &Path) {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../smolvla/tests/fixtures/tiny/lerobot");
    std::fs::create_dir_all(dir).unwrap();
    for e in std::fs::read_dir(&src).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), dir.join(e.file_name())).unwrap();
    }
    let cfg_file = dir.join("config.json");
    let mut c: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&cfg_file).unwrap()).unwrap();
    c["input_features"]["observation.state"]["shape"] = serde_json::json!([32]);
    c["output_features"]["action"]["shape"] = serde_json::json!([3]);
    std::fs::write(&cfg_file, c.to_string()).unwrap();
    let stats = vec![
        (
            "action.mean".to_string(),
            tch::Tensor::full([3], 0.1, tch::kind::FLOAT_CPU),
        ),
        (
            "action.std".to_string(),
            tch::Tensor::full([3], 0.5, tch::kind::FLOAT_CPU),
        ),
        (
            "observation.state.mean".to_string(),
            tch::Tensor::zeros([32], tch::kind::FLOAT_CPU),
        ),
        (
            "observation.state.std".to_string(),
            tch::Tensor::full([32], 2.0, tch::kind::FLOAT_CPU),
        ),
    ];
    let bytes = policy::weights::serialize(&stats, &Default::default()).unwrap();
    for f in [
        "policy_preprocessor_step_5_normalizer_processor.safetensors",
        "policy_postprocessor_step_0_unnormalizer_processor.safetensors",
    ] {
        std::fs::write(dir.join(f), &bytes).unwrap();
    }
}

#[test]
fn smolvla_from_a_lerobot_directory_pretrains_as_is_or_by_bc_and_trains() {
    use tch::{Kind, Tensor};
    let dir = tempfile::tempdir().unwrap();
    let lerobot = dir.path().join("lerobot");
    lerobot_dir_for_builtin(&lerobot);
    let ck = format!("policy.checkpoint={}", lerobot.display());
    // bc.epochs = 0: the checkpoint is the pretrained policy, its weights as they are.
    // A shorter horizon keeps the three scans short (an expert that needs longer keeps no
    // demonstration of its task; behaviour cloning needs one of any).
    let short = "suite.builtin.horizon=160";
    let as_is = cfg(&[
        &ck,
        short,
        "bc.epochs=0",
        "run.iterations=1",
        "run.scan_every=1",
    ]);
    let pre0 = dir.path().join("as_is");
    let out = train::pretrain::pretrain(&as_is, &pre0, false).unwrap();
    assert_eq!((out.bc.samples, out.bc.optimizer_steps), (0, 0));
    let bytes = read(&pre0, "ckpt/iter_000000/model.safetensors");
    let (agent, _) = Agent::from_bytes(&bytes, "as is", None).unwrap();
    let Agent::Vla(m) = agent else { unreachable!() };
    let (theirs, _) =
        policy::weights::deserialize(&read(&lerobot, "model.safetensors"), "lerobot").unwrap();
    let vars = m.vs.variables();
    for (n, t) in &theirs {
        assert!(
            vars[n].equal(&t.to_kind(Kind::Float)),
            "{n} is not the checkpoint's"
        );
    }
    // The directory's tokenizer, and its statistics both ways.
    let words = vec!["open the drawer".to_string()];
    let tok = smolvla::tokenize::LangTokenizer::from_dir(&lerobot).unwrap();
    let (want, _) = tok.encode(&words, 10, false).unwrap();
    assert!(m.tokens(&words).unwrap().0.equal(&want));
    let x = Tensor::ones([1, 50, 32], tch::kind::FLOAT_CPU);
    let u = m.unnormalize_actions(&x).unwrap();
    assert!(u
        .narrow(2, 0, 3)
        .allclose(&x.narrow(2, 0, 3).full_like(0.6), 1e-6, 1e-6, false));
    assert!(
        u.narrow(2, 3, 29).equal(&x.narrow(2, 3, 29)),
        "padded dims untouched"
    );
    let s = m.policy.normalizer.as_ref().unwrap();
    let n = s
        .apply("observation.state", &x.narrow(1, 0, 1).view([1, 32]), false)
        .unwrap();
    assert!(n.allclose(&n.full_like(0.5), 1e-6, 1e-6, false));

    // BC on top (labels normalised with the checkpoint's action statistics), then PPO.
    let bc = cfg(&[&ck, short, "run.iterations=1", "run.scan_every=1"]);
    let pre1 = dir.path().join("bc");
    let out = train::pretrain::pretrain(&bc, &pre1, false).unwrap();
    assert!(out.bc.optimizer_steps > 0 && out.bc.loss[0].is_finite());
    let run = dir.path().join("run");
    Trainer::start(bc, &pre1, &run, false)
        .unwrap()
        .run()
        .unwrap();
    let logs = log_lines(&run);
    assert_eq!(
        (logs.len(), &logs[0]["ratio_first"]),
        (1, &serde_json::json!(1.0))
    );
    assert!(scan_outcomes(&run, 1).as_array().unwrap().len() == 8);
}

/// An edit of a model file's tensors and metadata.
type Edit =
    dyn Fn(&mut Vec<(String, tch::Tensor)>, &mut std::collections::BTreeMap<String, String>);

#[test]
fn a_smolvla_model_file_that_is_not_whole_is_refused_naming_what_is_wrong() {
    let cfg = cfg(&[]);
    let suite = train::suites::build_suite(&cfg.suite).unwrap();
    let m =
        train::vla::VlaModel::build(&cfg, suite.spec(), policy::optim::Precision::Fp32, 1).unwrap();
    let bytes = m.to_bytes(&[]).unwrap();
    let (named, meta) = policy::weights::deserialize(&bytes, "m").unwrap();
    let edited = |f: &Edit| {
        let mut n: Vec<_> = named.iter().map(|(k, t)| (k.clone(), t.copy())).collect();
        let mut mt = meta.clone();
        f(&mut n, &mut mt);
        let b = policy::weights::serialize(&n, &mt).unwrap();
        match Agent::from_bytes(&b, "m.safetensors", None) {
            Ok(_) => panic!("an edited file was accepted"),
            Err(e) => e.to_string(),
        }
    };
    let e = edited(&|n, _| {
        n.push((
            "foo.bar".into(),
            tch::Tensor::zeros([2], tch::kind::FLOAT_CPU),
        ))
    });
    assert!(e.contains("foo.bar"), "{e}");
    let e = edited(&|n, _| n.retain(|(k, _)| k != "model.state_proj.weight"));
    assert!(
        e.contains("model.state_proj.weight") && e.contains("missing"),
        "{e}"
    );
    let e = edited(&|_, mt| {
        mt.remove("flowgate.smolvla.policy");
    });
    assert!(e.contains("flowgate.smolvla.policy"), "{e}");
    // An arm's tensors ride along and come back as the arm's.
    let arm = vec![(
        "controller.w".to_string(),
        tch::Tensor::ones([3], tch::kind::FLOAT_CPU),
    )];
    let (_, extra) = Agent::from_bytes(&m.to_bytes(&arm).unwrap(), "m", None).unwrap();
    assert_eq!(extra.len(), 1);
    assert_eq!(extra[0].0, "controller.w");
}
