//! Return-valued instruments: the common tare and Ever at half of it, and the screening rule
//! read from our own scan records and from the interchange CSV, with the paper's Kitchen-complete
//! numbers (fixed seeds 1.00, 1.98, 3.38; controller pooled 3.56; owner +1.44 against 1.20 → up;
//! strict margin 0.18 against 0.98 → within).

mod common;

use std::path::{Path, PathBuf};

use measure::input::{load, LoadOptions};
use measure::returns::return_collapse;
use measure::scan::{EpisodeOutcome, ScanKind, ScanRecord};
use measure::screen::screen_families;
use measure::target::Target;

const FAMILY: &str = "kitchen-complete";
const BASE: &str = "sha-base";

/// A scan of one task whose episodes have returns `m − sd` and `m + sd`: mean `m`, population
/// SD `sd`.
fn record(run: &str, arm: &str, seed: u64, it: u64, m: f64, sd: f64, weights: &str) -> ScanRecord {
    let mut r = common::record(
        run,
        arm,
        seed,
        it,
        if it == 0 {
            ScanKind::Tare
        } else {
            ScanKind::Canonical
        },
        "campaign",
        2,
        &[(FAMILY, 0, 2)],
    );
    r.weights_sha256 = weights.into();
    r.tasks[0].outcomes = [m - sd, m + sd]
        .iter()
        .enumerate()
        .map(|(e, &x)| EpisodeOutcome {
            episode: e as u64,
            success: false,
            steps: 280,
            episode_return: Some(x),
            failed: false,
            final_obs_digest: String::new(),
        })
        .collect();
    r
}

/// Per run: (name, arm, seed, [(iteration, mean return, within-evaluation SD)]), every run from
/// the base checkpoint with an iteration-0 return of 2.0 (so the level is 1.0).
type Spec<'a> = (&'a str, &'a str, u64, Vec<(u64, f64, f64)>);

fn kitchen() -> Vec<Spec<'static>> {
    let ev = |a: f64, b: f64, sd: f64| vec![(20, a, 0.1), (40, b, sd)];
    vec![
        // One fixed seed sits at 1.00 with an evaluation below the level of 1.0.
        ("F_s42", "F", 42, ev(0.5, 1.00, 0.30)),
        ("F_s43", "F", 43, ev(2.0, 1.98, 0.80)),
        ("F_s44", "F", 44, ev(3.0, 3.38, 0.50)),
        ("R_s42", "R", 42, ev(2.0, 2.00, 0.40)),
        ("R_s43", "R", 43, ev(2.0, 2.50, 0.60)),
        ("R_s44", "R", 44, ev(2.0, 3.00, 0.20)),
        ("K_s42", "K", 42, ev(3.0, 3.40, 0.70)),
        ("K_s43", "K", 43, ev(3.0, 3.50, 0.10)),
        ("K_s44", "K", 44, ev(3.0, 3.78, 0.50)),
    ]
}

fn write(root: &Path, runs: &[Spec]) -> PathBuf {
    let dir = root.join("runs");
    for (name, arm, seed, evals) in runs {
        let d = dir.join(name);
        common::write_record(&d, &record(name, arm, *seed, 0, 2.0, 0.5, BASE));
        for &(it, m, sd) in evals {
            common::write_record(&d, &record(name, arm, *seed, it, m, sd, "sha-later"));
        }
    }
    dir
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() < tol
}

#[test]
fn kitchen_complete_from_run_directories() {
    let dir = tempfile::tempdir().unwrap();
    let runs = write(dir.path(), &kitchen());
    let ds = load(&[runs], &LoadOptions::default()).unwrap();
    let r = return_collapse(&ds, None).unwrap();
    assert_eq!(r.families.len(), 1);
    let f = &r.families[0];
    assert_eq!(f.name, FAMILY);
    assert_eq!(f.base, format!("weights {BASE}"));
    assert!(close(f.common_tare, 2.0, 1e-12) && close(f.level.unwrap(), 1.0, 1e-12));
    let f42 = f.runs.iter().find(|x| x.run == "F_s42").unwrap();
    assert_eq!((f42.below, f42.evaluations.len()), (1, 2));
    assert!(f42.ever && f42.first_below == Some(20));
    // 1.00 is not strictly below 1.0.
    assert!(!f42.evaluations[1].below);
    assert!(close(f42.final_return, 1.0, 1e-12) && close(f42.final_sd.unwrap(), 0.3, 1e-12));
    assert!(f.runs.iter().filter(|x| x.run != "F_s42").all(|x| !x.ever));
    let text = r.to_text();
    assert!(
        text.contains("common tare 2.0000 over 9 runs from weights sha-base; level 1.0000")
            && text.contains("1/2"),
        "{text}"
    );

    let s = screen_families(&r, "F").unwrap();
    let k = s.arms.iter().find(|a| a.arm == "K").unwrap();
    assert!(close(k.mean, 3.56, 1e-12));
    assert!(close(k.difference, 1.44, 1e-12));
    assert!(close(k.others_min, 1.00, 1e-12) && close(k.others_max, 3.38, 1e-12));
    assert!(close(k.owner.seed_ruler, 1.196, 5e-4) && close(k.largest_eval_sd, 0.80, 1e-12));
    assert!(k.owner.outside_range && k.owner.exceeds_ruler && k.owner.separates);
    assert_eq!(k.direction, "up");
    assert!(close(k.strict.margin, 0.18, 1e-12));
    assert!(close(k.strict.ruler, 0.9767, 5e-4));
    assert!(!k.strict.separates);
    let text = s.to_text();
    assert!(
        text.contains("+1.44") && text.contains("yes up") && text.contains("0.18"),
        "{text}"
    );
}

#[test]
fn a_run_short_of_the_target_is_left_out_of_the_screening_and_named() {
    let dir = tempfile::tempdir().unwrap();
    let mut runs = kitchen();
    // A fourth controller seed that stopped at 20, far above everything: it would move K's mean.
    runs.push(("K_s45", "K", 45, vec![(20, 9.0, 0.1)]));
    let root = write(dir.path(), &runs);
    let ds = load(&[root], &LoadOptions::default()).unwrap();
    let r = return_collapse(&ds, None).unwrap();
    assert_eq!(r.target.as_ref().unwrap().iteration, 40);
    assert_eq!(r.short_runs.len(), 1);
    assert_eq!(r.short_runs[0].run, "K_s45");
    let f = &r.families[0];
    assert!(
        !f.runs
            .iter()
            .find(|x| x.run == "K_s45")
            .unwrap()
            .reached_target
    );
    // Its iteration-0 return still enters the common tare (every run of the family does).
    assert_eq!(f.runs.len(), 10);
    let s = screen_families(&r, "F").unwrap();
    let k = s.arms.iter().find(|a| a.arm == "K").unwrap();
    assert_eq!(k.seeds, vec![42, 43, 44]);
    assert!(close(k.mean, 3.56, 1e-12));
    assert_eq!(s.not_counted[0].run, "K_s45");
    assert!(
        s.to_text()
            .contains("not counted: K_s45 (arm K, seed 45): last complete scan at iteration 20"),
        "{}",
        s.to_text()
    );
    // Asked for 20, everyone counts.
    let r = return_collapse(&ds, Some(&Target::given(20, "--target-iteration"))).unwrap();
    assert!(r.short_runs.is_empty());
}

#[test]
fn runs_from_different_base_checkpoints_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let root = write(dir.path(), &kitchen());
    common::write_record(
        &root.join("R_s43"),
        &record("R_s43", "R", 43, 0, 2.0, 0.5, "sha-other"),
    );
    let ds = load(std::slice::from_ref(&root), &LoadOptions::default()).unwrap();
    let e = return_collapse(&ds, None).unwrap_err().to_string();
    assert!(
        e.contains("family kitchen-complete")
            && e.contains("2 different checkpoints")
            && e.contains("weights sha-other: R_s43"),
        "{e}"
    );
    // A tare that does not say what it scored cannot be shown to share the base.
    common::write_record(
        &root.join("R_s43"),
        &record("R_s43", "R", 43, 0, 2.0, 0.5, ""),
    );
    let ds = load(&[root], &LoadOptions::default()).unwrap();
    let e = return_collapse(&ds, None).unwrap_err().to_string();
    assert!(
        e.contains("run R_s43's iteration-0 scan") && e.contains("does not record the weights"),
        "{e}"
    );
}

#[test]
fn one_shared_tare_is_one_base_even_without_a_weights_record() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("runs");
    for (name, arm, seed, evals) in kitchen() {
        let d = root.join(name);
        for (it, m, sd) in evals {
            common::write_record(&d, &record(name, arm, seed, it, m, sd, ""));
        }
    }
    let pre = root.join("pretrained");
    let mut tare = record("pretrained", "bc", 0, 0, 2.5, 0.5, "");
    tare.kind = ScanKind::Tare;
    common::write_record(&pre, &tare);
    let ds = load(&[root], &LoadOptions::default()).unwrap();
    let r = return_collapse(&ds, None).unwrap();
    let f = &r.families[0];
    assert!(
        f.base.starts_with("the one tare scan run pretrained"),
        "{}",
        f.base
    );
    assert!(close(f.common_tare, 2.5, 1e-12));
    assert_eq!(r.not_measured[0].run, "pretrained");
}

#[test]
fn scans_without_returns_are_refused_naming_the_scan() {
    let dir = tempfile::tempdir().unwrap();
    let root = write(dir.path(), &kitchen());
    let mut old = record("K_s44", "K", 44, 40, 3.78, 0.5, "");
    for o in &mut old.tasks[0].outcomes {
        o.episode_return = None;
    }
    let p = common::write_record(&root.join("K_s44"), &old);
    let ds = load(std::slice::from_ref(&root), &LoadOptions::default()).unwrap();
    let e = return_collapse(&ds, None).unwrap_err().to_string();
    assert!(
        e.contains("run K_s44 iteration 40")
            && e.contains(&p.display().to_string())
            && e.contains("no episode returns"),
        "{e}"
    );
    // One outcome with a return and one without is a broken record, refused when read.
    let mut half: ScanRecord = record("K_s44", "K", 44, 40, 3.78, 0.5, "");
    half.tasks[0].outcomes[1].episode_return = None;
    common::write_record(&root.join("K_s44"), &half);
    let e = load(&[root], &LoadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("tasks[0].outcomes[1].return") && e.contains("1 of the task's 2 outcomes"),
        "{e}"
    );
}

#[test]
fn a_non_positive_common_tare_has_no_level() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("runs");
    let d = root.join("F_s1");
    common::write_record(&d, &record("F_s1", "F", 1, 0, -3.0, 0.5, BASE));
    common::write_record(&d, &record("F_s1", "F", 1, 20, -9.0, 0.5, BASE));
    let ds = load(&[root], &LoadOptions::default()).unwrap();
    let r = return_collapse(&ds, None).unwrap();
    let f = &r.families[0];
    assert_eq!(f.level, None);
    assert!(f.level_note.as_ref().unwrap().contains("not positive"));
    assert!(!f.runs[0].ever && f.runs[0].below == 0);
}

#[test]
fn csv_returns_give_the_same_reading() {
    let dir = tempfile::tempdir().unwrap();
    let mut csv = String::from(
        "run,arm,seed,iteration,task,successes,episodes,kind,instrument,return,return_sd,weights\n",
    );
    for (name, arm, seed, evals) in kitchen() {
        csv.push_str(&format!(
            "{name},{arm},{seed},0,{FAMILY},0,2,tare,lab,2.0,0.5,{BASE}\n"
        ));
        for (it, m, sd) in evals {
            csv.push_str(&format!(
                "{name},{arm},{seed},{it},{FAMILY},0,2,canonical,lab,{m},{sd},\n"
            ));
        }
    }
    let p = dir.path().join("kitchen.csv");
    std::fs::write(&p, csv).unwrap();
    let ds = load(&[p], &LoadOptions::default()).unwrap();
    let r = return_collapse(&ds, None).unwrap();
    let s = screen_families(&r, "F").unwrap();
    let k = s.arms.iter().find(|a| a.arm == "K").unwrap();
    assert!(close(k.difference, 1.44, 1e-12) && k.owner.separates && !k.strict.separates);
    assert!(close(k.strict.margin, 0.18, 1e-12));
}

fn csv_error(body: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.csv");
    std::fs::write(
        &p,
        format!(
            "run,arm,seed,iteration,task,successes,episodes,kind,instrument,return,return_sd,weights\n{body}"
        ),
    )
    .unwrap();
    load(&[p], &LoadOptions::default()).unwrap_err().to_string()
}

#[test]
fn bad_return_cells_name_the_row_and_column() {
    let e = csv_error("a,F,1,0,t,1,2,tare,lab,,0.5,w\n");
    assert!(
        e.contains("row 1 (line 2), column `return_sd`: a return_sd needs a return"),
        "{e}"
    );
    let e = csv_error("a,F,1,0,t,1,2,tare,lab,1.5,-0.5,w\n");
    assert!(
        e.contains("column `return_sd`: negative standard deviation -0.5"),
        "{e}"
    );
    let e = csv_error("a,F,1,0,t,1,2,tare,lab,NaN,0.5,w\n");
    assert!(
        e.contains("column `return`: NaN is not a finite number"),
        "{e}"
    );
    let e = csv_error("a,F,1,0,t,1,2,tare,lab,1,0.5,w\na,F,1,0,u,1,2,tare,lab,1,0.5,v\n");
    assert!(
        e.contains("row 2 (line 3), column `weights`")
            && e.contains("row 1 of the same scan names weights \"w\""),
        "{e}"
    );
}
