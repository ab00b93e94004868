//! Campaign families (the ReinFlow re-run, docs/campaigns.md): one campaign file names several
//! tasks — a family each, with its own suite, overrides and pretrained policy — and the same
//! arms × seeds run on every one. A family is run as the one-suite campaign [`expand`] derives
//! from it: its pretrained policy is `<output>/pretrained-<family>`, its runs
//! `<output>/runs/<family>-<arm>_s<seed>` (run names stay unique across families, since the
//! report names a run by its directory), and one report covers them all.

use serde::{Deserialize, Serialize};

use crate::error::{CampaignError, Result};
use crate::file::{valid_name, CampaignFile};

/// One family: a name, the suite its runs use, and overrides for its pretraining and runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FamilySection {
    /// Letters, digits, `.`, `_` and `-`.
    pub name: String,
    /// The suite, e.g. `mujoco:Hopper-v5`.
    pub suite: String,
    /// Overrides after the base's, for pretraining and for every run of the family.
    #[serde(default)]
    pub set: Vec<String>,
}

/// Checks the families of `c`, naming the key.
pub fn validate(c: &CampaignFile, origin: &str) -> Result<()> {
    let err =
        |key: String, reason: String| CampaignError::config(format!("{origin}: {key}"), reason);
    if c.families.is_empty() {
        return Ok(());
    }
    if c.suite.is_some() {
        return Err(err(
            "suite".into(),
            "a campaign with [[families]] takes each family's suite; remove the top-level one"
                .into(),
        ));
    }
    if c.pretrained.path.is_some() {
        return Err(err(
            "pretrained.path".into(),
            "each family makes its own pretrained policy (`make = true`)".into(),
        ));
    }
    let mut seen: Vec<&str> = Vec::new();
    for (i, f) in c.families.iter().enumerate() {
        let k = format!("families[{i}]");
        if !valid_name(&f.name) {
            return Err(err(
                format!("{k}.name"),
                format!("{:?}: use letters, digits, '.', '_' and '-'", f.name),
            ));
        }
        if seen.contains(&f.name.as_str()) {
            return Err(err(
                format!("{k}.name"),
                format!("{:?} is used by two families", f.name),
            ));
        }
        seen.push(&f.name);
        if f.suite.trim().is_empty() {
            return Err(err(format!("{k}.suite"), "must name a suite".into()));
        }
        if let Some(o) = f.set.iter().find(|o| !o.contains('=')) {
            return Err(err(format!("{k}.set"), format!("{o:?} is not key=value")));
        }
        if let Some(o) = f
            .set
            .iter()
            .find(|o| o.split('=').next().unwrap_or("").trim() == "suite.name")
        {
            return Err(err(
                format!("{k}.set"),
                format!("{o:?} contradicts the family's `suite`"),
            ));
        }
    }
    Ok(())
}

/// The one-suite campaigns a file runs: itself when it has no families, else one per family.
pub fn expand(c: &CampaignFile) -> Vec<CampaignFile> {
    if c.families.is_empty() {
        return vec![c.clone()];
    }
    c.families
        .iter()
        .map(|f| {
            let mut one = c.clone();
            one.families = Vec::new();
            one.family = Some(f.name.clone());
            one.suite = Some(f.suite.clone());
            one.base.set.extend(f.set.iter().cloned());
            one
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = r#"
name = "fam"
output = "out"
iterations = 2
scan_every = 1
seeds = [42, 43]
[pretrained]
make = true
[[families]]
name = "hopper"
suite = "mujoco:Hopper-v5"
set = ["suite.mujoco.horizon=40"]
[[families]]
name = "walker"
suite = "mujoco:Walker2d-v5"
[[arms]]
name = "F"
set = ["arm.kind=F"]
[[arms]]
name = "R"
set = ["arm.kind=R"]
"#;

    #[test]
    fn each_family_runs_every_arm_and_seed_under_its_own_names() {
        let c = CampaignFile::parse(TEXT, "t").unwrap();
        let e = expand(&c);
        assert_eq!(e.len(), 2);
        assert_eq!(e[0].suite.as_deref(), Some("mujoco:Hopper-v5"));
        assert_eq!(e[0].base.set, ["suite.mujoco.horizon=40"]);
        assert!(e[1].base.set.is_empty());
        let plan = crate::Plan::new(e[1].clone(), None, Some("/tmp/x".as_ref())).unwrap();
        let names: Vec<&str> = plan.runs.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "walker-F_s42",
                "walker-F_s43",
                "walker-R_s42",
                "walker-R_s43"
            ]
        );
        assert!(plan.pretrained.ends_with("pretrained-walker"));
        assert!(plan.runs[0].dir.ends_with("runs/walker-F_s42"));
        assert_eq!(plan.runs[0].config.suite.name, "mujoco:Walker2d-v5");
    }

    /// One run of a ReinFlow re-run preset, as the re-run defines it.
    fn check_reinflow_run(suite: &str, r: &crate::RunPlan) {
        // The kitchen expert is too slow for the horizon at more noise than 0.1.
        if suite.starts_with("kitchen-") {
            assert!(r.config.bc.expert_noise <= 0.1, "{}", r.name);
        }
        // Kitchen and Can keep their own horizons (280, 300) in every preset.
        if !suite.starts_with("mujoco:") {
            assert_eq!(r.config.suite.bridge.horizon, 0, "{}", r.name);
        }
        // F and K: the learned warm-up, then their σ as the std around the Euler step.
        let (warm, transition) = if r.arm == "R" {
            (0, "FlowSde")
        } else {
            (8, "Euler")
        };
        assert_eq!(r.config.arm.learned_warmup, warm, "{}", r.name);
        let got = format!("{:?}", r.config.arm.transition);
        assert_eq!(got, transition, "{}", r.name);
        // A teacher where no expert exists; the experts' demonstrations elsewhere.
        assert_eq!(
            r.config.bc.teacher,
            suite.starts_with("mujoco:"),
            "{}",
            r.name
        );
        // ShortCut for Kitchen partial and mixed, as in the re-run.
        let shortcut = matches!(suite, "kitchen-partial" | "kitchen-mixed");
        let flow = format!("{:?}", r.config.policy.flow);
        assert_eq!(flow == "Shortcut", shortcut, "{}: {flow}", r.name);
        let p = &r.config.policy;
        assert_eq!((p.chunk, p.exec_steps, p.denoise_steps), (4, 4, 4));
    }

    #[test]
    fn reinflow_presets_run_every_family_with_the_warm_up_on_f_and_k_only() {
        let locomotion = [
            "mujoco:Hopper-v5",
            "mujoco:Walker2d-v5",
            "mujoco:Ant-v5",
            "mujoco:Humanoid-v5",
        ];
        let bridge = [
            "kitchen-complete",
            "kitchen-partial",
            "kitchen-mixed",
            "robomimic-can",
        ];
        for name in [
            "reinflow-gym",
            "reinflow-gym-quick",
            "reinflow-robotics-quick",
        ] {
            let c = CampaignFile::preset(name).unwrap();
            let e = expand(&c);
            let suites: Vec<&str> = e.iter().map(|f| f.suite.as_deref().unwrap()).collect();
            // The full preset adds Kitchen and Can (scripted-expert BC); the quick ones split
            // it into locomotion and robotics.
            let want: Vec<&str> = match name {
                "reinflow-gym" => locomotion.iter().chain(&bridge).copied().collect(),
                "reinflow-gym-quick" => locomotion.to_vec(),
                _ => bridge.to_vec(),
            };
            assert_eq!(suites, want);
            for f in e {
                let suite = f.suite.clone().unwrap();
                let plan = crate::Plan::new(f, None, Some("/tmp/x".as_ref())).unwrap();
                assert_eq!(plan.runs.len(), 9);
                let mut grid: Vec<(&str, u64)> =
                    plan.runs.iter().map(|r| (r.arm.as_str(), r.seed)).collect();
                grid.sort();
                let mut want_grid: Vec<(&str, u64)> = ["F", "K", "R"]
                    .iter()
                    .flat_map(|a| [42, 43, 44].map(|s| (*a, s)))
                    .collect();
                want_grid.sort();
                assert_eq!(grid, want_grid, "{name}: arms × seeds");
                for r in &plan.runs {
                    check_reinflow_run(&suite, r);
                }
            }
        }
        // The run configuration the docs give for pretraining by hand resolves to the same
        // geometry.
        let text = include_str!("../../../configs/reinflow/locomotion.toml");
        let cfg = train::Config::resolve(Some(("locomotion.toml", text)), &[]).unwrap();
        assert_eq!(
            (
                cfg.policy.chunk,
                cfg.policy.exec_steps,
                cfg.policy.denoise_steps
            ),
            (4, 4, 4)
        );
    }

    #[test]
    fn a_family_campaign_refuses_a_top_level_suite_and_duplicate_names() {
        let bad = TEXT.replace("seeds = [42, 43]", "seeds = [42, 43]\nsuite = \"builtin\"");
        let e = CampaignFile::parse(&bad, "t").unwrap_err().to_string();
        assert!(e.contains("suite") && e.contains("families"), "{e}");
        let dup = TEXT.replace("name = \"walker\"", "name = \"hopper\"");
        let e = CampaignFile::parse(&dup, "t").unwrap_err().to_string();
        assert!(e.contains("families[1].name"), "{e}");
    }
}
