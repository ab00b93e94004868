//! SmolVLA as a PPO policy on the tiny configuration, on random images (CPU, seconds): the
//! ratio is exactly 1 at the first epoch, the sampler's log-densities are those of its own
//! chain, gradients reach exactly the trainable surface, and a BC step plus PPO-style update
//! steps run in all three precision regimes with the frozen side bit-identical.

use policy::optim::{AdamW, AdamWConfig, Precision};
use policy::{ChunkPolicy, LogProbMode, Observation, Sigma};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal, Uniform};
use smolvla::{Init, SmolVlaConfig, TrainGroup, ValueInput, VlaPolicy, VlaPolicyConfig};
use tch::{nn::VarStore, Device, Kind, Tensor};

fn randn(rng: &mut ChaCha8Rng, shape: &[i64]) -> Tensor {
    let n: i64 = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| StandardNormal.sample(rng)).collect();
    Tensor::from_slice(&v).view(shape)
}

fn uniform(rng: &mut ChaCha8Rng, shape: &[i64], lo: f32, hi: f32) -> Tensor {
    let n: i64 = shape.iter().product();
    let u = Uniform::new(lo, hi).unwrap();
    let v: Vec<f32> = (0..n).map(|_| u.sample(rng)).collect();
    Tensor::from_slice(&v).view(shape)
}

/// Random observations: one 48×64 camera (resized with padding to 64²), a second camera
/// absent on the last row, 6 tokens with the last one padded on the first row, a 5-wide state.
fn observation(b: i64, seed: u64) -> Observation {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let ids: Vec<i64> = (0..b * 6).map(|i| (i * 7 + seed as i64) % 96).collect();
    let mask = Tensor::ones([b, 6], (Kind::Bool, Device::Cpu));
    let _ = mask.get(0).get(5).fill_(0i64);
    let cam2 = Tensor::ones([b], (Kind::Bool, Device::Cpu));
    let _ = cam2.get(b - 1).fill_(0i64);
    Observation {
        state: randn(&mut rng, &[b, 5]),
        instr: None,
        images: vec![
            uniform(&mut rng, &[b, 3, 48, 64], 0.0, 1.0),
            uniform(&mut rng, &[b, 3, 64, 64], 0.0, 1.0),
        ],
        image_masks: vec![Tensor::ones([b], (Kind::Bool, Device::Cpu)), cam2],
        tokens: Some((Tensor::from_slice(&ids).view([b, 6]), mask)),
    }
}

fn tiny(precision: Precision, cfg: &VlaPolicyConfig) -> (VarStore, VlaPolicy) {
    let mut vs = VarStore::new(Device::Cpu);
    vs.set_kind(precision.param_kind());
    // Block rows 2 < batch 3: the sampler pads its last block.
    let p = VlaPolicy::new(&vs.root(), &SmolVlaConfig::tiny(), cfg, Init::Seeded(3), 11).unwrap();
    (vs, p)
}

fn cfg() -> VlaPolicyConfig {
    VlaPolicyConfig {
        act_dim: 7,
        exec_steps: 10,
        block_rows: 2,
        value_hidden: vec![32, 16],
        ..Default::default()
    }
}

fn max_abs(a: &Tensor, b: &Tensor) -> f64 {
    (a.to_kind(Kind::Double) - b.to_kind(Kind::Double))
        .abs()
        .max()
        .double_value(&[])
}

#[test]
fn sample_replays_bit_for_bit_and_the_first_epoch_ratio_is_exactly_one() {
    let (_vs, p) = tiny(Precision::Fp32, &cfg());
    let obs = observation(3, 1);
    let noise = randn(&mut ChaCha8Rng::seed_from_u64(2), &p.chain_shape(3));
    let sigma = Sigma::per_row(&[0.2f32, 0.1, 0.3]);
    let s = p.sample(&obs, &sigma, &noise, None).unwrap();
    assert_eq!(s.chain.size(), vec![3, 11, 50, 32]);
    assert_eq!(max_abs(&s.chain.select(1, 0), &noise.select(1, 0)), 0.0);
    assert_eq!(s.features.size(), vec![3, 48]);
    // The sampler's geometry replays its own chain exactly.
    let r = p.replay_blocked(&obs, &s.chain, &sigma, None).unwrap();
    assert_eq!(max_abs(&r.logprob, &s.logprob), 0.0);
    assert_eq!(max_abs(&r.value, &s.value), 0.0);
    // The update's one-pass geometry agrees up to rounding.
    let e = p.evaluate(&obs, &s.chain, &sigma, None).unwrap();
    let scale = s.logprob.abs().max().double_value(&[]);
    assert!(
        max_abs(&e.logprob, &s.logprob) < 1e-4 * scale,
        "{e:?} vs {s:?}"
    );
    assert!(max_abs(&e.features, &s.features) < 1e-4);
    // π_old is this forward, detached (as train::ppo takes it): the ratio is exactly 1.
    let ratio = (&e.logprob - e.logprob.detach()).exp();
    assert_eq!(max_abs(&ratio, &ratio.ones_like()), 0.0);
    assert!(e.logprob.requires_grad());
    // Each step's density is the Gaussian of its draw: −0.5·z² − log std − 0.5·log 2π summed
    // over the H×d = 10×7 executed slice, with z = the standard normal that drew it.
    let z = noise.select(1, 5).narrow(1, 0, 10).narrow(2, 0, 7);
    let quad = (z.square() * -0.5).sum_dim_intlist([1i64, 2].as_slice(), false, Kind::Float);
    let rest = &s.step_logprob.select(1, 4) - quad; // = −70·(log std + 0.5·log 2π), per row
    let log_std = -(&rest / 70.0) - 0.5 * (2.0 * std::f64::consts::PI).ln();
    let co = policy::sde::StepTable::of_grid(policy::sde::Grid::new(10)).coefficients(&s.sigma);
    assert!(max_abs(&log_std, &co.std.select(1, 4).log()) < 1e-4);
}

#[test]
fn single_mode_scores_only_each_rows_stochastic_step() {
    let c = VlaPolicyConfig {
        logprob: LogProbMode::Single,
        ..cfg()
    };
    let (_vs, p) = tiny(Precision::Fp32, &c);
    let obs = observation(3, 4);
    let noise = randn(&mut ChaCha8Rng::seed_from_u64(5), &p.chain_shape(3));
    let sigma = Sigma::per_row(&[0.2f32, 0.2, 0.2]);
    let step = Tensor::from_slice(&[0i64, 4, 9]);
    let s = p.sample(&obs, &sigma, &noise, Some(&step)).unwrap();
    let nonzero = s.step_logprob.ne(0.0).to_kind(Kind::Int64);
    assert_eq!(
        Vec::<i64>::try_from(nonzero.sum_dim_intlist([1i64].as_slice(), false, Kind::Int64))
            .unwrap(),
        vec![1, 1, 1]
    );
    assert_eq!(
        Vec::<i64>::try_from(nonzero.argmax(1, false)).unwrap(),
        vec![0, 4, 9]
    );
    let e = p.evaluate(&obs, &s.chain, &sigma, Some(&step)).unwrap();
    let scale = s.logprob.abs().max().double_value(&[]);
    assert!(max_abs(&e.logprob, &s.logprob) < 1e-4 * scale);
    let err = p.sample(&obs, &sigma, &noise, None).unwrap_err();
    assert!(err.to_string().contains("single"), "{err}");
}

/// Which tensors a backward pass reached: (name, group or "frozen", |grad| sum or None).
fn grads(vs: &VarStore) -> Vec<(String, Option<TrainGroup>, Option<f64>)> {
    let groups: std::collections::HashMap<String, TrainGroup> = VlaPolicy::trainable(vs)
        .into_iter()
        .map(|(n, _, g)| (n, g))
        .collect();
    let mut out: Vec<_> = vs
        .variables()
        .into_iter()
        .map(|(n, t)| {
            let g = t.grad();
            let mag = g
                .defined()
                .then(|| g.abs().sum(Kind::Double).double_value(&[]));
            let grp = groups.get(&n).copied();
            (n, grp, mag)
        })
        .collect();
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

/// The last kept text layer's query and output projections shape only that layer's output,
/// which the expert never reads (it reads every layer's K/V) and the heads read detached: their
/// adapters get no gradient (the paper's appendix counts 124 of 128 LoRA tensors moving — these
/// 4 at full size).
fn unreachable_lora(name: &str) -> bool {
    let last = SmolVlaConfig::tiny().vlm_layers() - 1;
    ["q_proj", "o_proj"]
        .iter()
        .any(|p| name.contains(&format!("layers.{last}.self_attn.{p}.lora_")))
}

#[test]
fn gradients_reach_exactly_the_trainable_surface() {
    let (vs, p) = tiny(Precision::Fp32, &cfg());
    let obs = observation(3, 7);
    let noise = randn(&mut ChaCha8Rng::seed_from_u64(8), &p.chain_shape(3));
    // The chain comes from the learned noise head (arm R) so that the noise head trains too.
    let s = p.sample(&obs, &Sigma::Learned, &noise, None).unwrap();
    let e = p.evaluate(&obs, &s.chain, &Sigma::Learned, None).unwrap();
    (e.logprob.mean(Kind::Float) + e.value.square().mean(Kind::Float)).backward();
    let (mut expert, mut lora_b, mut frozen) = (0, 0, 0);
    for (name, group, mag) in grads(&vs) {
        match group {
            None => {
                // Frozen: vision, connector, embeddings, text layers, lm_head.
                assert!(mag.is_none(), "frozen {name} received a gradient");
                assert!(name.starts_with("model.vlm_with_expert.vlm."), "{name}");
                frozen += 1;
            }
            Some(TrainGroup::Lora) if unreachable_lora(&name) => {
                assert!(mag.is_none(), "{name}: nothing reads it");
            }
            Some(TrainGroup::Lora) if name.contains("lora_A") => {
                // B starts at zero, so A's gradient is zero at the first step — but present.
                assert_eq!(mag, Some(0.0), "{name}");
            }
            Some(g) => {
                let m = mag.unwrap_or_else(|| panic!("trainable {name} ({g:?}) got no gradient"));
                // state_proj reaches the loss only through the frozen text layers' K/V: it
                // must still get a gradient, as must every expert tensor.
                assert!(m > 0.0, "{name} ({g:?}) has a zero gradient");
                match g {
                    TrainGroup::Expert => expert += 1,
                    TrainGroup::Lora => lora_b += 1,
                    _ => {}
                }
            }
        }
    }
    assert_eq!(
        lora_b,
        2 * 4 - 2,
        "B of q/k/v/o in both kept text layers, less the last's q/o"
    );
    assert!(
        expert > 20 && frozen > 40,
        "{expert} expert, {frozen} frozen tensors"
    );
    assert_eq!(
        p.lora_params,
        smolvla::lora::param_count(&SmolVlaConfig::tiny(), 8)
    );
}

#[test]
fn the_value_loss_reaches_only_the_value_head() {
    for input in [ValueInput::Features, ValueInput::Prefix] {
        let c = VlaPolicyConfig {
            value_input: input,
            ..cfg()
        };
        let (vs, p) = tiny(Precision::Fp32, &c);
        let obs = observation(3, 9);
        let noise = randn(&mut ChaCha8Rng::seed_from_u64(10), &p.chain_shape(3));
        let sigma = Sigma::per_row(&[0.2f32, 0.2, 0.2]);
        let e = p.evaluate(&obs, &noise, &sigma, None).unwrap();
        e.value.square().sum(Kind::Float).backward();
        for (name, _, mag) in grads(&vs) {
            let reached = mag.is_some_and(|m| m > 0.0);
            assert_eq!(reached, name.starts_with("value."), "{input:?}: {name}");
        }
    }
}

#[test]
fn the_paper_s_lora_count_at_full_size() {
    // 16 layers × rank 8 × (q 960+960, k 960+320, v 960+320, o 960+960) = 819,200.
    assert_eq!(
        smolvla::lora::param_count(&SmolVlaConfig::default(), 8),
        819_200
    );
}

/// A rollout batch: observations, stored chains, σ per row, advantages, returns.
struct Batch {
    obs: Observation,
    chain: Tensor,
    sigma: Sigma,
    adv: Tensor,
    ret: Tensor,
}

/// One PPO-style update epoch over the batch: clipped surrogate on the chain's log-density
/// and a squared value loss, one optimizer step; π_old is the first epoch's forward (as in
/// train::ppo). Returns max |r − 1|.
fn ppo_epoch(p: &VlaPolicy, opt: &mut AdamW, b: &Batch, old: &mut Option<Tensor>) -> f64 {
    opt.zero_grad();
    let e = ChunkPolicy::evaluate(p, &b.obs, &b.chain, &b.sigma, None).unwrap();
    let old_lp = old
        .get_or_insert_with(|| e.logprob.detach())
        .shallow_clone();
    let ratio = (&e.logprob - &old_lp).exp(); // r = π_θ / π_old
    let clipped = ratio.clamp(0.8, 1.2);
    let pl = -(&ratio * &b.adv)
        .minimum(&(&clipped * &b.adv))
        .mean(Kind::Float);
    let vl = (&e.value - &b.ret).square().mean(Kind::Float);
    (pl + vl).backward();
    opt.clip_grad_norm(1.0);
    opt.step();
    (&ratio - 1.0).abs().max().double_value(&[])
}

#[test]
fn tiny_bc_step_and_ppo_updates_in_every_precision() {
    for precision in [
        Precision::Fp32,
        Precision::Bf16Inplace,
        Precision::Fp32Master,
    ] {
        let (vs, p) = tiny(precision, &cfg());
        let frozen_before: Vec<(String, Tensor)> = vs
            .variables()
            .into_iter()
            .filter(|(_, t)| !t.requires_grad())
            .map(|(n, t)| (n, t.copy()))
            .collect();
        let params: Vec<(String, Tensor)> = VlaPolicy::trainable(&vs)
            .into_iter()
            .map(|(n, t, _)| (n, t))
            .collect();
        let before: Vec<Tensor> = params.iter().map(|(_, t)| t.copy()).collect();
        let handles = params
            .iter()
            .map(|(n, t)| (n.clone(), t.shallow_clone()))
            .collect();
        let mut opt = AdamW::new(handles, AdamWConfig::new(1e-3), precision).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let obs = observation(4, 3);
        // One behaviour-cloning step.
        let actions = randn(&mut rng, &[4, 50, 32]) * 0.5;
        let eps = randn(&mut rng, &[4, 50, 32]);
        let t = uniform(&mut rng, &[4], 0.05, 0.95);
        let mask = Tensor::ones([4, 50], (Kind::Float, Device::Cpu));
        opt.zero_grad();
        let bc = ChunkPolicy::bc_loss(&p, &obs, &actions, &mask, &t, &eps).unwrap();
        assert!(bc.double_value(&[]).is_finite());
        bc.backward();
        opt.step();
        // Three PPO epochs on one sampled batch.
        let sigma = Sigma::per_row(&[0.2f32; 4]);
        let noise = randn(&mut rng, &p.chain_shape(4));
        let s = ChunkPolicy::sample(&p, &obs, &sigma, &noise, None).unwrap();
        let batch = Batch {
            obs,
            chain: s.chain,
            sigma,
            adv: randn(&mut rng, &[4]),
            ret: randn(&mut rng, &[4]),
        };
        let mut old = None;
        let devs: Vec<f64> = (0..3)
            .map(|_| ppo_epoch(&p, &mut opt, &batch, &mut old))
            .collect();
        let tag = precision.as_str();
        assert_eq!(devs[0], 0.0, "{tag}: first-epoch ratio");
        assert!(
            devs[1] > 0.0 && devs.iter().all(|d| d.is_finite()),
            "{tag}: {devs:?}"
        );
        for (name, t) in &frozen_before {
            let now = &vs.variables()[name];
            assert!(now.equal(t), "{tag}: frozen {name} moved");
            assert_eq!(now.kind(), precision.param_kind(), "{tag}: {name}");
        }
        for ((name, t), was) in params.iter().zip(&before) {
            let reached = t.grad().defined();
            let noise_or_dead = name.starts_with("noise.") || unreachable_lora(name);
            assert_eq!(reached, !noise_or_dead, "{tag}: {name}");
            // Under bf16 an update below half an ulp is lost (the paper's swallowed updates):
            // norm weights at 1.0 may stay; every reached matrix moves.
            if reached && (precision == Precision::Fp32 || t.dim() == 2) {
                assert!(!t.equal(was), "{tag}: {name} did not move");
            }
        }
    }
}
