//! Arm K end to end: the lag, the gates, the standardization order, the ensemble spread, the
//! predictor's training, gradient isolation from the policy, and the exact resume.

use std::collections::HashMap;

use explore::ensemble::spread_of;
use explore::stats::{enter_then_standardize, standardize_then_enter_capped, Ema};
use explore::{Arm, Controller, ControllerConfig, StepView, UpdateView};
use policy::Sigma;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde_json::Value;
use tch::{Kind, Tensor};

const F: usize = 16;
const HIDDEN: [usize; 2] = [32, 16];

fn controller(cfg: &ControllerConfig, seed: u64) -> Controller {
    tch::set_num_threads(1);
    Controller::new(cfg, F, &HIDDEN, seed).expect("controller")
}

fn normals(rng: &mut ChaCha8Rng, shape: &[i64]) -> Tensor {
    let n: i64 = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| StandardNormal.sample(rng)).collect();
    Tensor::from_slice(&v).view(shape)
}

fn per_slot(p: Sigma) -> Vec<f32> {
    match p {
        Sigma::PerRow(v) => Vec::<f32>::try_from(&v).expect("f32 σ"),
        Sigma::EulerPerRow(_) => panic!("arm K runs Flow-SDE unless configured otherwise"),
        Sigma::Learned => panic!("arm K never routes to the learned head"),
    }
}

/// One ordinary step: standard-normal features, values near 0.
fn step(c: &mut Controller, rng: &mut ChaCha8Rng, n: i64) -> Vec<f32> {
    let f = normals(rng, &[n, F as i64]);
    let v = normals(rng, &[n]) * 0.1;
    per_slot(
        c.observe(StepView {
            features: &f,
            values: &v,
        })
        .expect("observe"),
    )
}

fn observe(c: &mut Controller, f: &Tensor, v: &Tensor) -> Vec<f32> {
    per_slot(
        c.observe(StepView {
            features: f,
            values: v,
        })
        .expect("observe"),
    )
}

fn hist(log: &serde_json::Map<String, Value>) -> HashMap<String, u64> {
    log["sigma_hist"]
        .as_object()
        .expect("sigma_hist")
        .iter()
        .map(|(k, v)| (k.clone(), v.as_u64().unwrap()))
        .collect()
}

/// An outlier feature row: every whitened input at the +5 clip.
fn outlier(n: i64) -> Tensor {
    Tensor::full([n, F as i64], 50.0, (Kind::Float, tch::Device::Cpu))
}

#[test]
fn sigma0_at_a_buffers_first_step_and_sigma_from_step_t_applied_at_t_plus_1() {
    let cfg = ControllerConfig::default();
    let mut c = controller(&cfg, 1);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    // Warm up past both gates: m ≥ 512 (4 slots × 130 steps) and iteration 8.
    c.begin_buffer(0, 4);
    for _ in 0..130 {
        step(&mut c, &mut rng, 4);
    }
    assert!(c.novelty().m() >= 512);
    let _ = c.take_log();

    let first = per_slot(c.begin_buffer(8, 4));
    assert_eq!(first, vec![0.3f32; 4], "a buffer starts at σ0");
    // Step 0 of the buffer: slot 2 sees a novel state; σ computed from it is returned now …
    let f = normals(&mut rng, &[4, F as i64]);
    f.narrow(0, 2, 1).copy_(&outlier(1));
    let v = Tensor::zeros([4], (Kind::Float, tch::Device::Cpu));
    let out0 = observe(&mut c, &f, &v);
    let rec = c.last_step().unwrap().clone();
    assert!(rec.novel[2], "z = {}", rec.novelty_z[2]);
    assert_eq!(out0, rec.sigma);
    assert!(out0[2] == 0.42f32 || out0[2] == 0.3f32, "{out0:?}");
    // … and was not applied at step 0: only σ0 was.
    let log0 = c.take_log();
    assert_eq!(hist(&log0), HashMap::from([("0.3".to_string(), 4)]));
    // Step 1 is taken with step 0's σ: that is what the applied histogram counts now.
    step(&mut c, &mut rng, 4);
    let log1 = c.take_log();
    let mut want: HashMap<String, u64> = HashMap::new();
    for s in &out0 {
        *want.entry(format!("{s}")).or_default() += 1;
    }
    assert_eq!(hist(&log1), want);
    let mean = out0.iter().map(|&s| s as f64).sum::<f64>() / 4.0;
    assert!((log1["sigma_mean"].as_f64().unwrap() - mean).abs() < 1e-12);
    // The next buffer starts at σ0 again, whatever was pending.
    assert_ne!(c.pending(), &[0.3f32; 4]);
    assert_eq!(per_slot(c.begin_buffer(8, 4)), vec![0.3f32; 4]);
}

#[test]
fn novelty_flag_needs_512_scores_seen_before_the_step() {
    let cfg = ControllerConfig::default();
    // Same seed and inputs; the outlier comes when 511 or 512 scores have been seen.
    let run = |ordinary: usize| {
        let mut c = controller(&cfg, 3);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        c.begin_buffer(0, 1);
        for _ in 0..ordinary {
            step(&mut c, &mut rng, 1);
        }
        let zero = Tensor::zeros([1], (Kind::Float, tch::Device::Cpu));
        let sigma = observe(&mut c, &outlier(1), &zero);
        (c.last_step().unwrap().clone(), sigma, c.novelty().m())
    };
    let (a, sa, ma) = run(511);
    assert_eq!(a.m, 511, "the current score is not counted at the gate");
    assert_eq!(ma, 512, "it enters afterwards");
    assert!(a.novelty_z[0] > 1.28, "z = {}", a.novelty_z[0]);
    assert!(!a.novel[0]);
    assert_eq!(
        sa,
        vec![0.12f32],
        "familiar and competent (competence gated off)"
    );
    let (b, sb, _) = run(512);
    assert_eq!(b.m, 512);
    assert!(b.novelty_z[0] > 1.28);
    assert!(b.novel[0]);
    assert_eq!(
        sb,
        vec![0.3f32],
        "novel, competence gated off → M[novel, high]"
    );
}

#[test]
fn competence_flag_is_held_off_through_outer_iteration_7() {
    let cfg = ControllerConfig::default();
    let mut c = controller(&cfg, 5);
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let low_value = Tensor::from_slice(&[-10.0f32, 0.0]);
    for it in 0..10u64 {
        c.begin_buffer(it, 2);
        for _ in 0..20 {
            step(&mut c, &mut rng, 2);
        }
        observe(&mut c, &normals(&mut rng, &[2, F as i64]), &low_value);
        let rec = c.last_step().unwrap();
        assert!(rec.value_z[0] < -0.5, "v = {}", rec.value_z[0]);
        assert_eq!(rec.low[0], it >= 8, "iteration {it}");
        // With m < 512 the novelty flag is off: familiar, so σ = 0.12 or 0.36.
        let want = if it >= 8 { 0.36f32 } else { 0.12 };
        assert_eq!(rec.sigma[0], want, "iteration {it}");
    }
}

/// The paper's order on hand-computed numbers (decay 0.5; eps 0 so the numbers are exact).
#[test]
fn value_and_spread_enter_before_standardizing_novelty_after_and_capped() {
    // Value/spread: step [1, 3] enters first → weights 0.5, 1: μ = 7/3, σ² = 8/9, and the
    // standardized readings are (1 − 7/3)/(2√2/3) = −√2 and (3 − 7/3)/(2√2/3) = 1/√2.
    let mut e = Ema::new(0.5);
    let z = enter_then_standardize(&mut e, &[1.0, 3.0], 0.0);
    assert!((z[0] + 2f64.sqrt()).abs() < 1e-12 && (z[1] - 0.5f64.sqrt()).abs() < 1e-12);

    // Novelty, cap at μ + 1·SD: step 1 = [3] (nothing earlier: z = 0), step 2 = [1]
    // (z = (1 − 3)/0 → −∞ with eps 0; use eps 1 to keep it finite: −2/1 = −2), then step 3 =
    // [5, 2], both standardized against the statistics after steps 1–2 (μ = 5/3, σ² = 8/9):
    // z = (5 − 5/3)/sqrt(8/9 + 1), (2 − 5/3)/sqrt(8/9 + 1).
    let mut n = Ema::new(0.5);
    assert_eq!(
        standardize_then_enter_capped(&mut n, &[3.0], 1.0, 1.0),
        vec![0.0]
    );
    assert_eq!(
        standardize_then_enter_capped(&mut n, &[1.0], 1.0, 1.0),
        vec![-2.0]
    );
    assert!((n.mean() - 5.0 / 3.0).abs() < 1e-12 && (n.var() - 8.0 / 9.0).abs() < 1e-12);
    let z3 = standardize_then_enter_capped(&mut n, &[5.0, 2.0], 1.0, 1.0);
    let sd = (8.0f64 / 9.0 + 1.0).sqrt();
    assert!((z3[0] - (5.0 - 5.0 / 3.0) / sd).abs() < 1e-12);
    assert!((z3[1] - (2.0 - 5.0 / 3.0) / sd).abs() < 1e-12);
    // They entered one at a time, each capped by the statistics just before it: 5 → 5/3 + √(8/9);
    // 2 is below the new cap and enters as it is. Checked against the non-incremental
    // definition of the weighted mean and variance of the entered sequence.
    let c1 = 5.0 / 3.0 + (8.0f64 / 9.0).sqrt();
    let entered = [3.0, 1.0, c1];
    let (mu, var) = weighted(&entered, 0.5);
    assert!(2.0 < mu + var.sqrt());
    let (mu, var) = weighted(&[3.0, 1.0, c1, 2.0], 0.5);
    assert!((n.mean() - mu).abs() < 1e-12 && (n.var() - var).abs() < 1e-12);
    assert_eq!(n.count(), 4);
}

/// Weighted mean and variance of `xs` with weights d^(n−1−k), from the definition.
fn weighted(xs: &[f64], d: f64) -> (f64, f64) {
    let n = xs.len();
    let w: Vec<f64> = (0..n).map(|k| d.powi((n - 1 - k) as i32)).collect();
    let sw: f64 = w.iter().sum();
    let mu = xs.iter().zip(&w).map(|(x, w)| x * w).sum::<f64>() / sw;
    let var = xs
        .iter()
        .zip(&w)
        .map(|(x, w)| w * (x - mu).powi(2))
        .sum::<f64>()
        / sw;
    (mu, var)
}

/// The controller applies that order to its own readings, pooled over slots in slot order.
#[test]
fn controller_standardizes_its_readings_in_the_papers_order() {
    let cfg = ControllerConfig::default();
    let mut c = controller(&cfg, 7);
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    c.begin_buffer(0, 3);
    for _ in 0..40 {
        step(&mut c, &mut rng, 3);
    }
    let (nov0, val0, spr0) = (
        c.novelty().score_stats().clone(),
        c.value_stats().clone(),
        c.spread_stats().clone(),
    );
    let f = normals(&mut rng, &[3, F as i64]);
    let v = Tensor::from_slice(&[0.5f32, -0.2, 0.1]);
    observe(&mut c, &f, &v);
    let rec = c.last_step().unwrap().clone();
    let eps = cfg.stat_eps;
    let mut nov = nov0.clone();
    let z = standardize_then_enter_capped(&mut nov, &rec.novelty_raw, cfg.novelty_cap_sd, eps);
    assert_eq!(z, rec.novelty_z);
    for (i, r) in rec.novelty_raw.iter().enumerate() {
        assert_eq!(
            rec.novelty_z[i],
            nov0.standardize(*r, eps),
            "earlier steps only"
        );
    }
    assert_eq!(&nov, c.novelty().score_stats());
    assert_eq!(rec.m, nov0.count());
    let mut val = val0;
    let vz = enter_then_standardize(
        &mut val,
        &[0.5f32 as f64, -0.2f32 as f64, 0.1f32 as f64],
        eps,
    );
    assert_eq!(vz, rec.value_z);
    assert_eq!(&val, c.value_stats());
    let mut spr = spr0;
    assert_eq!(
        enter_then_standardize(&mut spr, &rec.spread_raw, eps),
        rec.spread_z
    );
    assert_eq!(&spr, c.spread_stats());
    // The raw scores are the RND scores of this step's features under whitening that already
    // includes them.
    assert_eq!(c.novelty().scores_of(&f), rec.novelty_raw);
}

#[test]
fn spread_is_the_sample_sd_across_heads_and_half_the_gap_with_one_head() {
    // Five heads reading 1..5 at a state: sample SD = sqrt(10/4).
    let heads: Vec<Vec<f64>> = (1..=5).map(|k| vec![k as f64]).collect();
    assert!((spread_of(&heads, &[0.0])[0] - 2.5f64.sqrt()).abs() < 1e-12);
    // Two heads 1 and 3: |1 − 3|/√2.
    assert!((spread_of(&[vec![1.0], vec![3.0]], &[9.0])[0] - 2f64.sqrt()).abs() < 1e-12);
    // One head: half the absolute difference to the PPO critic.
    assert_eq!(spread_of(&[vec![1.0, -2.0]], &[4.0, -1.0]), vec![1.5, 0.5]);

    let cfg = ControllerConfig {
        ensemble_size: 1,
        ..ControllerConfig::default()
    };
    let mut c = controller(&cfg, 9);
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    c.begin_buffer(0, 4);
    let f = normals(&mut rng, &[4, F as i64]);
    let v = Tensor::from_slice(&[1.0f32, -1.0, 0.25, 3.0]);
    observe(&mut c, &f, &v);
    let head = &c.ensemble().predict(&f)[0];
    let rec = c.last_step().unwrap();
    let vs = [1.0f32, -1.0, 0.25, 3.0];
    for ((s, h), v) in rec.spread_raw.iter().zip(head).zip(vs) {
        assert_eq!(*s, (v as f64 - h).abs() / 2.0);
    }
}

#[test]
fn predictor_training_lowers_the_score_of_the_states_it_was_trained_on() {
    let cfg = ControllerConfig::default();
    let mut c = controller(&cfg, 11);
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    c.begin_buffer(0, 8);
    let mut feats = Vec::new();
    for _ in 0..32 {
        let f = normals(&mut rng, &[8, F as i64]);
        observe(&mut c, &f, &(normals(&mut rng, &[8]) * 0.1));
        feats.push(f);
    }
    let batch = Tensor::cat(&feats, 0);
    let returns = normals(&mut rng, &[256]);
    let before = c.novelty().scores_of(&batch);
    let whiten_before = c.novelty().whitening().clone();
    c.update(UpdateView {
        iteration: 0,
        features: &batch,
        returns: &returns,
    })
    .unwrap();
    assert_eq!(
        c.novelty().whitening(),
        &whiten_before,
        "update does not move the whitening"
    );
    let after = c.novelty().scores_of(&batch);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    assert!(
        mean(&after) < 0.9 * mean(&before),
        "{} → {}",
        mean(&before),
        mean(&after)
    );
    let lower = before.iter().zip(&after).filter(|(b, a)| a < b).count();
    assert!(lower > 240, "{lower} of 256 states scored lower");
    let log = c.take_log();
    let (pb, pa) = (
        log["predictor_loss_before"].as_f64().unwrap(),
        log["predictor_loss_after"].as_f64().unwrap(),
    );
    // The loss is the batch mean of the raw score, so it matches the scores before and after.
    assert!((pb - mean(&before)).abs() < 1e-5 * pb && (pa - mean(&after)).abs() < 1e-5 * pa);
    let (eb, ea) = (
        log["ensemble_loss_before"].as_f64().unwrap(),
        log["ensemble_loss_after"].as_f64().unwrap(),
    );
    assert!(ea < eb, "ensemble fit {eb} → {ea}");
    let cells: f64 = log["cell_frac"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_f64().unwrap())
        .sum();
    assert!((cells - 1.0).abs() < 1e-12);
    assert_eq!(log["samples"].as_u64(), Some(256));
    assert_eq!(log["m"].as_u64(), Some(256));
}

fn bits(t: &Tensor) -> Vec<u8> {
    let t = t.detach().contiguous();
    let n = t.numel() * t.kind().elt_size_in_bytes();
    let mut out = vec![0u8; n];
    t.copy_data_u8(&mut out, t.numel());
    out
}

#[test]
fn no_gradient_from_the_controller_reaches_the_policy_or_its_critic() {
    use policy::{FlowPolicy, PolicyConfig};
    tch::set_num_threads(1);
    let pcfg = PolicyConfig {
        obs_dim: 6,
        act_dim: 3,
        hidden: F,
        depth: 2,
        prefix_dim: 16,
        value_hidden: HIDDEN.to_vec(),
        block_rows: 8,
        ..PolicyConfig::default()
    };
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let p = FlowPolicy::new(&vs.root(), &pcfg, &mut ChaCha8Rng::seed_from_u64(13)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let b = 8i64;
    let words: Vec<String> = (0..b).map(|i| format!("open drawer {}", i % 2)).collect();
    let instr = p.encode_instructions(&words);
    let sigma = Tensor::from_slice(&[0.3f32; 8]);
    let mut c = controller(&ControllerConfig::default(), 15);
    c.begin_buffer(0, b as usize);
    let mut feats = Vec::new();
    let mut values = Vec::new();
    // Sampling records no graph; the update's replay does. Features and values attached to
    // the graph are what a careless controller could leak gradients through.
    let attached = |rng: &mut ChaCha8Rng| {
        let obs = normals(rng, &[b, 6]);
        let s = p
            .sample(
                &obs,
                &instr,
                &Sigma::PerRow(sigma.shallow_clone()),
                &normals(rng, &[b, 11, 8, 4]),
                None,
            )
            .unwrap();
        p.evaluate(
            &obs,
            &instr,
            &s.chain,
            &Sigma::PerRow(sigma.shallow_clone()),
            None,
        )
        .unwrap()
    };
    // Give every policy parameter a gradient first, so "untouched" is a real comparison.
    let s0 = attached(&mut rng);
    (s0.logprob.sum(Kind::Float) + s0.value.sum(Kind::Float) + s0.features.sum(Kind::Float))
        .backward();
    let snapshot: Vec<(String, Vec<u8>, Option<Vec<u8>>)> = vs
        .variables()
        .into_iter()
        .map(|(n, t)| {
            let g = t.grad();
            (n, bits(&t), g.defined().then(|| bits(&g)))
        })
        .collect();
    assert!(snapshot.iter().any(|(_, _, g)| g.is_some()));
    for _ in 0..4 {
        let s = attached(&mut rng);
        assert!(s.features.requires_grad() && s.value.requires_grad());
        observe(&mut c, &s.features, &s.value);
        feats.push(s.features);
        values.push(s.value);
    }
    let batch = Tensor::cat(&feats, 0);
    let returns = Tensor::cat(&values, 0) + 1.0;
    assert!(batch.requires_grad() && returns.requires_grad());
    c.update(UpdateView {
        iteration: 0,
        features: &batch,
        returns: &returns,
    })
    .unwrap();
    for (name, w, g) in &snapshot {
        let t = &vs.variables()[name];
        assert_eq!(&bits(t), w, "{name} changed");
        let now = t.grad();
        assert_eq!(
            now.defined().then(|| bits(&now)),
            *g,
            "{name}'s gradient changed"
        );
    }
    // The check can fail: a loss on the features that is not detached does move them.
    batch.sum(Kind::Float).backward();
    let moved = snapshot.iter().any(|(name, _, g)| {
        let now = vs.variables()[name].grad();
        now.defined().then(|| bits(&now)) != *g
    });
    assert!(
        moved,
        "a non-detached use would have reached the policy's gradients"
    );
}

/// All model and state tensors as bytes, by name.
fn dump(c: &Controller) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = c
        .model_tensors()
        .into_iter()
        .chain(c.state_tensors())
        .map(|(n, t)| (n, bits(&t)))
        .collect();
    v.sort();
    v
}

/// Names whose bytes differ between two dumps (or exist in one only).
fn differ(a: &[(String, Vec<u8>)], b: &[(String, Vec<u8>)]) -> Vec<String> {
    let bm: HashMap<&String, &Vec<u8>> = b.iter().map(|(n, v)| (n, v)).collect();
    let mut out: Vec<String> = a
        .iter()
        .filter(|(n, v)| bm.get(n) != Some(&v))
        .map(|(n, _)| n.clone())
        .collect();
    if a.len() != b.len() {
        out.push(format!("{} vs {} tensors", a.len(), b.len()));
    }
    out
}

/// Through the safetensors bytes the trainer writes.
fn through_file(named: Vec<(String, Tensor)>) -> HashMap<String, Tensor> {
    let bytes = policy::weights::serialize(&named, &Default::default()).unwrap();
    policy::weights::deserialize(&bytes, "test.safetensors")
        .unwrap()
        .0
        .into_iter()
        .collect()
}

/// Drives a controller through `iters` outer iterations of 2 buffers × `steps` steps and an
/// update, from `start`; then `tail` more steps of a new buffer (mid-iteration).
fn drive(
    c: &mut Controller,
    rng: &mut ChaCha8Rng,
    start: u64,
    iters: u64,
    tail: usize,
) -> Vec<Vec<f32>> {
    let n = 4i64;
    let steps = 6;
    let mut sigmas = Vec::new();
    for it in start..start + iters {
        let mut feats = Vec::new();
        for _ in 0..2 {
            sigmas.push(per_slot(c.begin_buffer(it, n as usize)));
            for _ in 0..steps {
                let f = normals(rng, &[n, F as i64]);
                let v = normals(rng, &[n]);
                sigmas.push(observe(c, &f, &v));
                feats.push(f);
            }
        }
        let batch = Tensor::cat(&feats, 0);
        let returns = normals(rng, &[batch.size()[0]]);
        c.update(UpdateView {
            iteration: it,
            features: &batch,
            returns: &returns,
        })
        .unwrap();
        if it % 2 == 0 {
            sigmas.push(vec![c.take_log().len() as f32]);
        }
    }
    if tail > 0 {
        sigmas.push(per_slot(c.begin_buffer(start + iters, n as usize)));
        for _ in 0..tail {
            let f = normals(rng, &[n, F as i64]);
            let v = normals(rng, &[n]);
            sigmas.push(observe(c, &f, &v));
        }
    }
    sigmas
}

#[test]
fn state_round_trips_and_a_resumed_controller_continues_bit_identically() {
    let cfg = ControllerConfig {
        novelty_min_count: 40,
        competence_warmup: 2,
        ensemble_batch: 16,
        ..ControllerConfig::default()
    };
    let mut a = controller(&cfg, 21);
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    drive(&mut a, &mut rng, 0, 3, 3);
    let model = through_file(a.model_tensors());
    let state = through_file(a.state_tensors());
    // A fresh controller from another seed: everything that matters must come from the files.
    let mut b = controller(&cfg, 999);
    assert_ne!(dump(&a), dump(&b));
    b.load(&model, &state).unwrap();
    assert_eq!(differ(&dump(&a), &dump(&b)), Vec::<String>::new());
    let mut rng_b = rng.clone();
    let mut tail_a = Vec::new();
    let mut tail_b = Vec::new();
    for _ in 0..3 {
        tail_a.push(step(&mut a, &mut rng, 4));
        tail_b.push(step(&mut b, &mut rng_b, 4));
    }
    let sa = drive(&mut a, &mut rng, 3, 3, 0);
    let sb = drive(&mut b, &mut rng_b, 3, 3, 0);
    assert_eq!(tail_a, tail_b);
    assert_eq!(sa, sb);
    assert_eq!(a.take_log(), b.take_log());
    assert_eq!(differ(&dump(&a), &dump(&b)), Vec::<String>::new());
    // Right after a log the histogram is empty: zero-length tensors survive the file too.
    let mut c = controller(&cfg, 5);
    c.load(
        &through_file(a.model_tensors()),
        &through_file(a.state_tensors()),
    )
    .unwrap();
    assert_eq!(differ(&dump(&a), &dump(&c)), Vec::<String>::new());
    // The run really used the table, not only σ0 and 0.12.
    let distinct: std::collections::BTreeSet<u32> =
        sa.iter().flatten().map(|s| s.to_bits()).collect();
    assert!(distinct.len() >= 3, "{distinct:?}");
}

#[test]
fn a_failed_load_names_the_tensor_and_changes_nothing() {
    let cfg = ControllerConfig::default();
    let mut a = controller(&cfg, 31);
    let mut rng = ChaCha8Rng::seed_from_u64(32);
    drive(&mut a, &mut rng, 0, 1, 2);
    let model = through_file(a.model_tensors());
    let mut state = through_file(a.state_tensors());
    state.remove("controller.stats.value");
    let mut b = controller(&cfg, 33);
    let before = dump(&b);
    let err = b.load(&model, &state).unwrap_err().to_string();
    assert!(err.contains("controller.stats.value"), "{err}");
    assert_eq!(differ(&dump(&b), &before), Vec::<String>::new());
    // A checkpoint of another ensemble size is refused too.
    let state = through_file(a.state_tensors());
    let mut c3 = controller(
        &ControllerConfig {
            ensemble_size: 3,
            ..cfg.clone()
        },
        34,
    );
    assert!(c3.load(&model, &state).is_err());
}

#[test]
fn bad_input_gets_an_error_naming_what_is_wrong() {
    let cfg = ControllerConfig::default();
    let mut c = controller(&cfg, 41);
    let f = Tensor::zeros([2, F as i64], (Kind::Float, tch::Device::Cpu));
    let v = Tensor::zeros([2], (Kind::Float, tch::Device::Cpu));
    let e = c
        .observe(StepView {
            features: &f,
            values: &v,
        })
        .unwrap_err();
    assert!(e.to_string().contains("before begin_buffer"), "{e}");
    c.begin_buffer(0, 3);
    let e = c
        .observe(StepView {
            features: &f,
            values: &v,
        })
        .unwrap_err();
    assert!(
        e.to_string().contains("observe features") && e.to_string().contains("[3, 16]"),
        "{e}"
    );
    let f3 = Tensor::zeros([3, F as i64], (Kind::Float, tch::Device::Cpu));
    let _ = f3.get(1).get(5).fill_(f64::NAN);
    let v3 = Tensor::zeros([3], (Kind::Float, tch::Device::Cpu));
    let e = c
        .observe(StepView {
            features: &f3,
            values: &v3,
        })
        .unwrap_err();
    assert!(e.to_string().contains("row 1 column 5"), "{e}");
    assert_eq!(
        c.novelty().m(),
        0,
        "a rejected step leaves the statistics alone"
    );
    let e = c
        .update(UpdateView {
            iteration: 4,
            features: &f,
            returns: &v,
        })
        .unwrap_err();
    assert!(e.to_string().contains("iteration 4"), "{e}");
    let bad = ControllerConfig {
        decay: 1.0,
        ..ControllerConfig::default()
    };
    let e = Controller::new(&bad, F, &HIDDEN, 1)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("arm.controller.decay"), "{e}");
}

mod props {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig { cases: 12, ..ProptestConfig::default() })]

        /// Over arbitrary finite streams (any scale), every σ is a table value and every
        /// statistic and reading stays finite.
        #[test]
        fn sigma_stays_in_the_reachable_set_and_statistics_stay_finite(
            seed in 0u64..1000,
            scale in prop::sample::select(vec![1e-3f64, 1.0, 1e3, 1e6]),
            slots in 1usize..5,
            iteration in 0u64..12,
        ) {
            let cfg = ControllerConfig { novelty_min_count: 8, ..ControllerConfig::default() };
            let reach: Vec<f32> = explore::rule::reachable(&cfg).iter().map(|&s| s as f32).collect();
            let mut c = controller(&cfg, seed);
            let mut rng = ChaCha8Rng::seed_from_u64(seed + 1);
            c.begin_buffer(iteration, slots);
            for _ in 0..12 {
                let f = normals(&mut rng, &[slots as i64, F as i64]) * scale;
                let v = normals(&mut rng, &[slots as i64]) * scale;
                let s = observe(&mut c, &f, &v);
                for x in &s {
                    prop_assert!(reach.contains(x), "{x}");
                }
                let r = c.last_step().unwrap();
                for x in r.novelty_raw.iter().chain(&r.novelty_z).chain(&r.value_z).chain(&r.spread_z) {
                    prop_assert!(x.is_finite());
                }
            }
            for e in [c.novelty().score_stats(), c.value_stats(), c.spread_stats()] {
                prop_assert!(e.mean().is_finite() && e.var().is_finite() && e.var() >= 0.0);
            }
            prop_assert!(c.novelty().whitening().var().iter().all(|v| v.is_finite() && *v >= 0.0));
        }

        /// The incremental update equals the weighted definition.
        #[test]
        fn ema_equals_its_definition(xs in prop::collection::vec(-1e3f64..1e3, 1..60), d in 0.5f64..0.999) {
            let mut e = Ema::new(d);
            for &x in &xs { e.push(x); }
            let (mu, var) = weighted(&xs, d);
            prop_assert!((e.mean() - mu).abs() < 1e-9 * (1.0 + mu.abs()));
            prop_assert!((e.var() - var).abs() < 1e-7 * (1.0 + var));
        }
    }
}
