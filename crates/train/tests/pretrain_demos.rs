//! `flowgate pretrain` from the scripted experts when none of their episodes succeeds: a clear
//! error naming `bc.expert_noise` and the episodes tried, and no checkpoint.

mod common;

#[test]
fn no_successful_demonstration_is_an_error_naming_the_expert_noise() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("bc");
    // Five steps are too few for any built-in expert (the quickest needs about 60).
    let cfg = common::tiny(&[
        "suite.builtin.horizon=5",
        "suite.builtin.success_hold=1",
        "bc.demos_per_task=1",
    ]);
    let suite = train::suites::build_suite(&cfg.suite).unwrap();
    let wanted: usize = train::pretrain::demo_budgets(&cfg, suite.as_ref())
        .unwrap()
        .iter()
        .sum();
    let e = match train::pretrain::pretrain(&cfg, &out, false) {
        Ok(_) => panic!("pretrain made a policy without demonstrations"),
        Err(e) => e.to_string(),
    };
    assert!(e.contains("bc.expert_noise"), "{e}");
    assert!(e.contains("noise 0.3"), "{e}");
    // At most three episodes tried per wanted demonstration, all of them failing.
    assert!(
        e.contains(&format!(
            "none of the {} expert episodes on builtin",
            3 * wanted
        )),
        "{e}"
    );
    assert!(!out.join("ckpt").exists());
}
