//! The PPO update on a real (small) policy: the first ratio is exactly 1 in every precision
//! regime, every epoch is one optimizer step over the whole buffer, the update's numeric
//! geometry is its own (not the sampler's row blocks), and a non-finite loss never reaches the
//! weights.

use policy::optim::{AdamW, AdamWConfig, Precision};
use policy::Sigma;
use tch::{Kind, Tensor};
use train::agent::{Cond, ObsRows};
use train::config::PpoConfig;
use train::model::{PolicyModel, ACTOR_PREFIXES, CRITIC_PREFIXES};
use train::ppo::{update, Batch};
use train::rng;
use train::rollout::sample_rows;

fn small_model() -> PolicyModel {
    small_model_in(Precision::Fp32)
}

fn small_model_in(precision: Precision) -> PolicyModel {
    let cfg = policy::PolicyConfig {
        obs_dim: 5,
        act_dim: 2,
        hidden: 32,
        depth: 2,
        prefix_dim: 16,
        value_hidden: vec![16, 8],
        block_rows: 8,
        ..Default::default()
    };
    PolicyModel::new(&cfg, precision, 3).unwrap()
}

fn batch(model: &PolicyModel, rows: i64) -> Batch {
    batch_at(model, rows, Sigma::constant(0.25, rows as usize))
}

fn batch_at(model: &PolicyModel, rows: i64, plan: Sigma) -> Batch {
    let mut r = rng::stream(5, "test", 0);
    let obs = rng::normal_tensor(&mut r, &[rows, 5]);
    let instr = model
        .policy
        .encode_instructions(&vec!["push the block".to_string(); rows as usize]);
    let (s, _) = sample_rows(
        model,
        &ObsRows::state_instr(&obs, &instr),
        &[],
        &plan,
        &mut r,
    )
    .unwrap();
    let adv = rng::normal_tensor(&mut r, &[rows]);
    Batch {
        obs,
        images: None,
        cond: Cond::instr(&instr),
        cameras: Vec::new(),
        returns: &s.value + &adv,
        chain: s.chain,
        sigma: plan,
        stoch_step: None,
        old_logprob: s.logprob,
        old_value: s.value,
        advantages: adv,
    }
}

fn weights(model: &PolicyModel) -> Vec<(String, Vec<u8>)> {
    model
        .named()
        .into_iter()
        .map(|(n, t)| {
            let t = t.to_kind(Kind::Float).contiguous();
            let mut b = vec![0u8; t.numel() * 4];
            t.copy_data_u8(&mut b, t.numel());
            (n, b)
        })
        .collect()
}

fn optimizers(model: &PolicyModel) -> (AdamW, AdamW) {
    (
        AdamW::new(
            model.params(ACTOR_PREFIXES),
            AdamWConfig::new(1e-4),
            model.precision,
        )
        .unwrap(),
        AdamW::new(
            model.params(CRITIC_PREFIXES),
            AdamWConfig::new(1e-4),
            model.precision,
        )
        .unwrap(),
    )
}

#[test]
fn first_ratio_is_exactly_one_and_each_epoch_is_one_step_over_the_buffer() {
    tch::set_num_threads(1);
    let model = small_model();
    let b = batch(&model, 37);
    let (mut a, mut c) = optimizers(&model);
    let cfg = PpoConfig {
        micro_batch: 10,
        ..Default::default()
    };
    let before = weights(&model);
    let st = update(&model, &mut a, &mut c, &b, &cfg).unwrap();
    assert_eq!(st.ratio_first_mean, 1.0);
    assert_eq!(st.ratio_first_max_dev, 0.0);
    assert_eq!(st.optimizer_steps, 4);
    assert_eq!(st.samples_per_step, vec![37; 4]);
    assert_eq!(a.steps(), 4);
    assert_eq!(
        st.approx_kl_per_epoch[0], 0.0,
        "no update before the first epoch's step"
    );
    assert!(st.nonfinite.is_none());
    assert_ne!(before, weights(&model));
    // The noise head is not in the graph for arms F and K: it must not move (no weight decay either).
    let noise_before: Vec<_> = before
        .iter()
        .filter(|(n, _)| n.starts_with("noise."))
        .collect();
    let after = weights(&model);
    let noise_after: Vec<_> = after
        .iter()
        .filter(|(n, _)| n.starts_with("noise."))
        .collect();
    assert_eq!(noise_before, noise_after);
}

#[test]
fn nan_loss_stops_the_update_and_never_reaches_the_weights() {
    tch::set_num_threads(1);
    let model = small_model();
    let mut b = batch(&model, 20);
    let mut adv = Vec::<f32>::try_from(&b.advantages).unwrap();
    adv[13] = f32::NAN;
    b.advantages = Tensor::from_slice(&adv);
    let (mut a, mut c) = optimizers(&model);
    let before = weights(&model);
    let cfg = PpoConfig {
        micro_batch: 8,
        normalize_advantages: false,
        ..Default::default()
    };
    let st = update(&model, &mut a, &mut c, &b, &cfg).unwrap();
    assert!(
        st.nonfinite.as_deref().unwrap_or("").contains("epoch 0"),
        "{:?}",
        st.nonfinite
    );
    assert_eq!(st.optimizer_steps, 0);
    assert_eq!(before, weights(&model));
    assert_eq!(a.steps(), 0);
}

#[test]
fn first_ratio_is_exactly_one_in_both_bf16_regimes() {
    // In bf16 the sampler's 16-row geometry and the update's one-pass geometry round
    // differently; π_old comes from the update's own epoch-0 forward, so the ratio is still 1.
    tch::set_num_threads(1);
    for precision in [Precision::Bf16Inplace, Precision::Fp32Master] {
        let model = small_model_in(precision);
        let b = batch(&model, 29);
        let (mut a, mut c) = optimizers(&model);
        let cfg = PpoConfig {
            micro_batch: 12,
            ..Default::default()
        };
        let st = update(&model, &mut a, &mut c, &b, &cfg).unwrap();
        assert_eq!(st.ratio_first_mean, 1.0, "{precision:?}");
        assert_eq!(st.ratio_first_max_dev, 0.0, "{precision:?}");
        assert_eq!(st.approx_kl_per_epoch[0], 0.0, "{precision:?}");
        assert_eq!(st.optimizer_steps, 4);
        assert!(st.rollout_logprob_max_dev.is_finite());
    }
}

#[test]
fn first_ratio_is_exactly_one_under_the_learned_noise_head_and_the_head_trains() {
    // Arm R: the chains come from the noise head's per-element std around the Euler mean; the
    // update replays them under the same transition, in every precision regime.
    tch::set_num_threads(1);
    for precision in [
        Precision::Fp32,
        Precision::Bf16Inplace,
        Precision::Fp32Master,
    ] {
        let model = small_model_in(precision);
        let b = batch_at(&model, 23, Sigma::Learned);
        let (mut a, mut c) = optimizers(&model);
        let cfg = PpoConfig {
            micro_batch: 8,
            ..Default::default()
        };
        let before = weights(&model);
        let st = update(&model, &mut a, &mut c, &b, &cfg).unwrap();
        assert_eq!(st.ratio_first_mean, 1.0, "{precision:?}");
        assert_eq!(st.ratio_first_max_dev, 0.0, "{precision:?}");
        assert_eq!(st.approx_kl_per_epoch[0], 0.0, "{precision:?}");
        assert_eq!(st.optimizer_steps, 4);
        assert!(st.nonfinite.is_none());
        let noise = |w: &[(String, Vec<u8>)]| -> Vec<Vec<u8>> {
            w.iter()
                .filter(|(n, _)| n.starts_with("noise."))
                .map(|(_, b)| b.clone())
                .collect()
        };
        // In fp32 every step moves it (bf16 may round a small step away).
        if precision == Precision::Fp32 {
            assert_ne!(
                noise(&before),
                noise(&weights(&model)),
                "the noise head trains"
            );
        }
    }
}

#[test]
fn the_update_does_not_depend_on_the_samplers_row_blocks() {
    // Same weights, same buffer, two sampler geometries (block_rows 8 and 5): the update runs
    // in its own geometry, so the weights after it are bit-identical.
    tch::set_num_threads(1);
    let model = small_model();
    let b = batch(&model, 23);
    let bytes = model.to_bytes(&[]).unwrap();
    let after = |rows: usize| {
        let (mut m, _) = PolicyModel::from_bytes(&bytes, "test", None).unwrap();
        m.policy.cfg.block_rows = rows;
        let (mut a, mut c) = optimizers(&m);
        let cfg = PpoConfig {
            micro_batch: 10,
            ..Default::default()
        };
        let st = update(&m, &mut a, &mut c, &b, &cfg).unwrap();
        (weights(&m), st.approx_kl_per_epoch)
    };
    let (w8, kl8) = after(8);
    let (w5, kl5) = after(5);
    assert_eq!(kl8, kl5);
    assert!(w8 == w5, "the update moved with the sampler's block_rows");
    // The rollout's log-density (its 8-row blocks) agrees with the update's one-pass
    // geometry up to rounding only.
    let (mut a, mut c) = optimizers(&model);
    let st = update(&model, &mut a, &mut c, &b, &PpoConfig::default()).unwrap();
    assert!(
        st.rollout_logprob_max_dev < 1e-3,
        "{}",
        st.rollout_logprob_max_dev
    );
}
