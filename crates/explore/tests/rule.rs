//! Eq. 1–3 of the paper, clause by clause: the two gates, the table, the clip, the preset.

use explore::rule::{self, Cell};
use explore::{ControllerConfig, RuleTable};
use proptest::prelude::*;
use serde::Deserialize;

#[test]
fn reachable_values_are_the_papers_four_and_the_clip_never_binds_on_them() {
    let cfg = ControllerConfig::default();
    let got = rule::reachable(&cfg);
    // Cell::ALL order: novel/low, novel/high, familiar/low, familiar/high.
    let want = [0.42, 0.30, 0.36, 0.12];
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < 1e-12, "{got:?}");
        assert_eq!(*g as f32, w as f32);
    }
    let t = &cfg.table;
    for (cell, m) in
        Cell::ALL
            .iter()
            .zip([t.novel_low, t.novel_high, t.familiar_low, t.familiar_high])
    {
        let (n, l) = cell.flags();
        let unclipped = cfg.sigma0 * m;
        assert!(unclipped > cfg.clip_min && unclipped < cfg.clip_max);
        assert_eq!(rule::sigma(n, l, &cfg), unclipped, "{cell:?}");
    }
}

#[test]
fn the_clip_binds_when_a_cell_leaves_the_band() {
    let cfg = ControllerConfig {
        sigma0: 0.6,
        ..ControllerConfig::default()
    };
    assert_eq!(rule::sigma(true, true, &cfg), 0.7); // 0.84 → 0.7
    let cfg = ControllerConfig {
        sigma0: 0.2,
        ..ControllerConfig::default()
    };
    assert_eq!(rule::sigma(false, false, &cfg), 0.1); // 0.08 → 0.1
}

#[test]
fn design_notes_variant_gives_0_21_in_the_familiar_low_cell() {
    let cfg = ControllerConfig {
        table: RuleTable {
            familiar_low: 0.7,
            ..RuleTable::default()
        },
        ..ControllerConfig::default()
    };
    assert!((rule::sigma(false, true, &cfg) - 0.21).abs() < 1e-12);
    // The running rule raises that cell above σ0; the variant lowers it.
    assert!(rule::sigma(false, true, &ControllerConfig::default()) > 0.3);
    assert!(rule::sigma(false, true, &cfg) < 0.3);
}

#[derive(Deserialize)]
struct Preset {
    arm: PresetArm,
}
#[derive(Deserialize)]
struct PresetArm {
    kind: String,
    controller: ControllerConfig,
}

#[test]
fn design_notes_preset_file_sets_arm_k_and_only_the_familiar_low_cell() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/presets/design-notes.toml"
    );
    let text = std::fs::read_to_string(path).expect("configs/presets/design-notes.toml");
    let p: Preset = toml::from_str(&text).expect("preset parses");
    assert_eq!(p.arm.kind, "K");
    let want = ControllerConfig {
        table: RuleTable {
            familiar_low: 0.7,
            ..RuleTable::default()
        },
        ..ControllerConfig::default()
    };
    assert_eq!(p.arm.controller, want);
    assert!((p.arm.controller.cell_sigma(false, true) - 0.21).abs() < 1e-12);
}

#[test]
fn novelty_gate_needs_m_of_at_least_512_and_z_strictly_above_1_28() {
    let cfg = ControllerConfig::default();
    assert!(!rule::novel(3.0, 511, &cfg));
    assert!(rule::novel(3.0, 512, &cfg));
    assert!(rule::novel(1.2801, 10_000, &cfg));
    assert!(!rule::novel(1.28, 10_000, &cfg));
}

#[test]
fn competence_gate_is_off_for_outer_iterations_0_to_7_and_live_from_8() {
    let cfg = ControllerConfig::default();
    for o in 0..8 {
        assert!(!rule::low_competence(-5.0, 5.0, o, &cfg), "iteration {o}");
    }
    assert!(rule::low_competence(-0.51, 0.0, 8, &cfg)); // low value alone
    assert!(rule::low_competence(0.0, 1.01, 8, &cfg)); // high spread alone
    assert!(!rule::low_competence(-0.5, 1.0, 8, &cfg)); // both thresholds strict
    assert!(!rule::low_competence(0.0, 0.0, 200, &cfg));
}

proptest! {
    /// Whatever the readings, σ is one of the four table values.
    #[test]
    fn sigma_is_always_one_of_the_reachable_values(
        z in -1e6f64..1e6, v in -1e6f64..1e6, s in -1e6f64..1e6,
        m in 0u64..2000, o in 0u64..300,
    ) {
        let cfg = ControllerConfig::default();
        let n = rule::novel(z, m, &cfg);
        let l = rule::low_competence(v, s, o, &cfg);
        let sigma = rule::sigma(n, l, &cfg);
        prop_assert!(rule::reachable(&cfg).contains(&sigma));
        prop_assert_eq!(Cell::of(n, l).flags(), (n, l));
    }
}
