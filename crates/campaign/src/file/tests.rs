use super::*;

const MIN: &str = r#"
name = "t"
output = "out"
iterations = 4
scan_every = 2
seeds = [1, 2]
[pretrained]
make = true
[[arms]]
name = "F"
set = ["arm.kind=F"]
[[arms]]
name = "F0.15"
set = ["arm.kind=F", "arm.fixed_sigma=0.15"]
seeds = [1]
"#;

#[test]
fn arms_take_the_campaign_seeds_unless_they_give_their_own() {
    let c = CampaignFile::parse(MIN, "t.toml").unwrap();
    let v: Vec<(String, u64)> = c
        .arm_seeds()
        .into_iter()
        .map(|(a, s)| (a.name.clone(), s))
        .collect();
    assert_eq!(
        v,
        vec![("F".into(), 1), ("F".into(), 2), ("F0.15".into(), 1)]
    );
    assert_eq!(c.executor.kind, "local");
    assert!(c.repeats.final_checkpoints && c.repeats.pretrained);
}

#[test]
fn the_campaign_suite_comes_first_and_no_override_may_contradict_it() {
    let c = CampaignFile::parse(
        &MIN.replace(
            "seeds = [1, 2]\n",
            "seeds = [1, 2]\nsuite = \"gym:Pendulum-v1\"\n",
        ),
        "t.toml",
    )
    .unwrap();
    assert_eq!(
        c.base_sets(),
        vec!["suite.name=\"gym:Pendulum-v1\"".to_string()]
    );
    let cfg = train::Config::resolve(None, &c.base_sets()).unwrap();
    assert_eq!(cfg.suite.name, "gym:Pendulum-v1");
    assert!(CampaignFile::parse(MIN, "t.toml")
        .unwrap()
        .base_sets()
        .is_empty());
    let e = CampaignFile::parse(
        &MIN.replace("seeds = [1, 2]\n", "seeds = [1, 2]\nsuite = \"builtin\"\n")
            .replace("\"arm.kind=F\"]", "\"arm.kind=F\", \"suite.name=builtin\"]"),
        "t.toml",
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("suite") && e.contains("contradict"), "{e}");
}

#[test]
fn unknown_key_is_named_with_its_line() {
    let e = CampaignFile::parse(&MIN.replace("scan_every", "scan_evry"), "t.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("t.toml") && e.contains("scan_evry"), "{e}");
    let e = CampaignFile::parse(&format!("{MIN}\n[executor]\njbos = 3\n"), "t.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("jbos") && e.contains("line"), "{e}");
}

#[test]
fn bad_values_are_named() {
    for (from, to, key) in [
        ("name = \"F0.15\"", "name = \"F 0.15\"", "arms[1].name"),
        ("name = \"F0.15\"", "name = \"F\"", "arms[1].name"),
        ("seeds = [1]\n", "seeds = [1, 1]\n", "arms[1].seeds"),
        ("iterations = 4", "iterations = 0", "iterations"),
        (
            "set = [\"arm.kind=F\"]",
            "set = [\"run.iterations=9\"]",
            "arms[0].set",
        ),
        ("make = true", "make = false", "pretrained"),
    ] {
        let text = MIN.replacen(from, to, 1);
        let e = CampaignFile::parse(&text, "t.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains(key), "{to}: {e}");
    }
    let e = CampaignFile::parse(&format!("{MIN}\n[executor]\nkind = \"pbs\"\n"), "t.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("executor.kind") && e.contains("pbs"), "{e}");
}

#[test]
fn shipped_presets_parse_and_have_the_paper_shape() {
    let p = CampaignFile::preset("paper").unwrap();
    assert_eq!((p.iterations, p.scan_every), (200, 20));
    let runs: Vec<String> = p
        .arm_seeds()
        .into_iter()
        .map(|(a, s)| format!("{}_s{s}", a.name))
        .collect();
    assert_eq!(
        runs,
        [
            "F_s1337",
            "F_s2337",
            "F_s3337",
            "R_s1337",
            "R_s2337",
            "R_s3337",
            "K_s1337",
            "K_s2337",
            "K_s3337",
            "F0.18_s1337",
            "F0.15_s1337",
            "F0.15_s2337",
            "F-fp32m_s1337",
            "K-fp32m_s1337"
        ]
    );
    // The paper's regime: bf16 in place for every run (and the BC tare), the pilot pair
    // with an fp32 master on top.
    assert_eq!(p.base.set, ["precision=bf16-inplace"]);
    let pilot: Vec<(&str, &[String])> = p
        .arms
        .iter()
        .filter(|a| a.name.ends_with("-fp32m"))
        .map(|a| (a.name.as_str(), a.set.as_slice()))
        .collect();
    assert_eq!(pilot.len(), 2);
    for (name, set) in pilot {
        assert_eq!(
            set.last().map(String::as_str),
            Some("precision=fp32-master"),
            "{name}"
        );
    }
    // `paper-fp32` is the same campaign in fp32 without the pilot.
    let f = CampaignFile::preset("paper-fp32").unwrap();
    assert_eq!(
        (f.iterations, f.scan_every, f.arm_seeds().len()),
        (200, 20, 12)
    );
    assert!(f.base.set.iter().all(|s| !s.starts_with("precision")));
    assert_eq!(f.output, std::path::PathBuf::from("runs/paper-fp32"));
    // LIBERO-10's: the paper's pool and protocol through the run defaults, bf16 in place.
    let l = CampaignFile::preset("libero10-paper").unwrap();
    assert_eq!(l.suite.as_deref(), Some("libero-10"));
    assert_eq!(
        (l.iterations, l.scan_every, l.arm_seeds().len()),
        (200, 20, 9)
    );
    assert!(l
        .base_sets()
        .contains(&"precision=bf16-inplace".to_string()));
    let q = CampaignFile::preset("quick").unwrap();
    let qa: Vec<&str> = q.arms.iter().map(|a| a.name.as_str()).collect();
    assert_eq!(qa, ["F", "R", "K", "F0.18", "F0.15"]);
    assert!(CampaignFile::preset("nope")
        .unwrap_err()
        .to_string()
        .contains("quick"));
}
