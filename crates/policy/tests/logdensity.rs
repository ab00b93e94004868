//! Log-density consistency of the Flow-SDE sampler: a chain replayed in the sampler's geometry
//! gives back, bit for bit, what the sampler recorded, whatever the batch composition; the
//! update's one-pass replay (all K steps as one batch, the first layer's loop-invariant columns
//! computed once) is the same function up to rounding, value, features and gradients included,
//! and equal to the textbook step-by-step formulation.

use policy::sde::{gaussian_logp, sde_transition, Grid};
use policy::{FlowKind, FlowPolicy, LogProbMode, PolicyConfig, Sigma};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use tch::{nn, Device, Kind, Tensor};

fn cfg(mode: LogProbMode) -> PolicyConfig {
    cfg_of(mode, FlowKind::Reflow)
}

fn cfg_of(mode: LogProbMode, flow: FlowKind) -> PolicyConfig {
    PolicyConfig {
        flow,
        obs_dim: 6,
        act_dim: 3,
        hidden: 64,
        depth: 2,
        prefix_dim: 32,
        value_hidden: vec![32, 16],
        logprob: mode,
        block_rows: 8,
        ..PolicyConfig::default()
    }
}

fn normals(rng: &mut ChaCha8Rng, shape: &[i64]) -> Tensor {
    let n: i64 = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| StandardNormal.sample(rng)).collect();
    Tensor::from_slice(&v).view(shape)
}

type Setup = (nn::VarStore, FlowPolicy, Tensor, Tensor, Tensor);

fn setup(mode: LogProbMode, b: i64) -> Setup {
    setup_of(mode, b, FlowKind::Reflow)
}

fn setup_of(mode: LogProbMode, b: i64, flow: FlowKind) -> Setup {
    tch::set_num_threads(1);
    let vs = nn::VarStore::new(Device::Cpu);
    let c = cfg_of(mode, flow);
    let p = FlowPolicy::new(&vs.root(), &c, &mut ChaCha8Rng::seed_from_u64(7)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let obs = normals(&mut rng, &[b, 6]);
    let words: Vec<String> = (0..b)
        .map(|i| format!("press button number {}", i % 3))
        .collect();
    let instr = p.encode_instructions(&words);
    let noise = normals(&mut rng, &[b, 11, 8, 4]);
    (vs, p, obs, instr, noise)
}

fn bits(t: &Tensor) -> Vec<u32> {
    Vec::<f32>::try_from(t.flatten(0, -1))
        .unwrap()
        .iter()
        .map(|x| x.to_bits())
        .collect()
}

fn max_rel_dev(a: &Tensor, b: &Tensor) -> f64 {
    let scale = a.abs().max().double_value(&[]).max(1.0);
    (a - b).abs().max().double_value(&[]) / scale
}

#[test]
fn the_sampler_geometry_replay_equals_the_rollout_bit_for_bit() {
    let (_vs, p, obs, instr, noise) = setup(LogProbMode::Joint, 13);
    let sigma = Tensor::from_slice(&[0.25f32; 13]);
    let s = p
        .sample(
            &obs,
            &instr,
            &Sigma::PerRow(sigma.shallow_clone()),
            &noise,
            None,
        )
        .unwrap();
    let e = p
        .replay_blocked(
            &obs,
            &instr,
            &s.chain,
            &Sigma::PerRow(sigma.shallow_clone()),
            None,
        )
        .unwrap();
    assert_eq!(bits(&s.logprob), bits(&e.logprob));
    assert_eq!(bits(&s.value), bits(&e.value));
    assert_eq!(bits(&s.features), bits(&e.features));
}

#[test]
fn the_one_pass_replay_is_the_sampler_up_to_rounding() {
    let (_vs, p, obs, instr, noise) = setup(LogProbMode::Joint, 13);
    let sigma = Tensor::from_slice(&[0.25f32; 13]);
    let s = p
        .sample(
            &obs,
            &instr,
            &Sigma::PerRow(sigma.shallow_clone()),
            &noise,
            None,
        )
        .unwrap();
    let e = p
        .evaluate(
            &obs,
            &instr,
            &s.chain,
            &Sigma::PerRow(sigma.shallow_clone()),
            None,
        )
        .unwrap();
    for (what, a, b) in [
        ("logprob", &s.logprob, &e.logprob),
        ("step_logprob", &s.step_logprob, &e.step_logprob),
        ("value", &s.value, &e.value),
        ("features", &s.features, &e.features),
        ("sigma", &s.sigma, &e.sigma),
    ] {
        let d = max_rel_dev(a, b);
        assert!(d < 1e-5, "{what}: relative deviation {d}");
    }
}

/// The textbook formulation: each step through `VelocityNet::forward` on `[x; e(t); prefix]`
/// and `sde_transition`, summed step by step.
fn step_by_step_logprob(
    p: &FlowPolicy,
    obs: &Tensor,
    instr: &Tensor,
    chain: &Tensor,
    sigma: &Tensor,
) -> Tensor {
    let g = Grid::new(p.cfg.denoise_steps);
    let prefix = p.prefix(obs, instr);
    let b = obs.size()[0];
    let mut total = Tensor::zeros([b], (Kind::Float, Device::Cpu));
    for i in 0..g.steps {
        let x = chain.select(1, i as i64);
        let t = Tensor::full([b], g.t(i), (Kind::Float, Device::Cpu));
        let (v, _) = p.net.forward(&x, &t, &prefix);
        let tr = sde_transition(&x, &v, g.t(i), g.delta(), sigma);
        let next = chain.select(1, i as i64 + 1);
        total += gaussian_logp(&next, &tr.mean, &tr.std, p.cfg.exec_steps as i64, 3);
    }
    total
}

#[test]
fn both_replays_equal_the_step_by_step_formulation() {
    both_replays_equal_the_step_by_step_formulation_for(FlowKind::Reflow);
}

/// The ShortCut flow samples with its velocity conditioned on the step size 1/K
/// (`VelocityNet::forward` of `ShortcutVelocity`): the same three identities hold — the sampler
/// geometry's replay is bit-exact, the update's one-pass replay is the sampler up to rounding
/// (PPO's first ratio is 1), and both equal the step-by-step formulation.
#[test]
fn shortcut_flow_log_densities_replay_like_the_reflow_ones() {
    let (_vs, p, obs, instr, noise) = setup_of(LogProbMode::Joint, 13, FlowKind::Shortcut);
    let sigma = Tensor::from_slice(&[0.25f32; 13]);
    let s = p
        .sample(
            &obs,
            &instr,
            &Sigma::PerRow(sigma.shallow_clone()),
            &noise,
            None,
        )
        .unwrap();
    let blocked = p
        .replay_blocked(
            &obs,
            &instr,
            &s.chain,
            &Sigma::PerRow(sigma.shallow_clone()),
            None,
        )
        .unwrap();
    assert_eq!(bits(&s.logprob), bits(&blocked.logprob));
    assert_eq!(bits(&s.value), bits(&blocked.value));
    let e = p
        .evaluate(
            &obs,
            &instr,
            &s.chain,
            &Sigma::PerRow(sigma.shallow_clone()),
            None,
        )
        .unwrap();
    let ratio = (&e.logprob - &s.logprob).exp();
    let dev = (ratio - 1.0).abs().max().double_value(&[]);
    assert!(dev < 1e-4, "first PPO ratio deviates from 1 by {dev}");
    assert!(max_rel_dev(&s.features, &e.features) < 1e-5);
    both_replays_equal_the_step_by_step_formulation_for(FlowKind::Shortcut);
}

fn both_replays_equal_the_step_by_step_formulation_for(flow: FlowKind) {
    let (_vs, p, obs, instr, noise) = setup_of(LogProbMode::Joint, 10, flow);
    let sigma = Tensor::from_slice(&[0.2f32, 0.25, 0.3, 0.15, 0.25, 0.1, 0.4, 0.25, 0.2, 0.3]);
    let s = p
        .sample(
            &obs,
            &instr,
            &Sigma::PerRow(sigma.shallow_clone()),
            &noise,
            None,
        )
        .unwrap();
    let want = tch::no_grad(|| step_by_step_logprob(&p, &obs, &instr, &s.chain, &sigma));
    let e = p
        .evaluate(
            &obs,
            &instr,
            &s.chain,
            &Sigma::PerRow(sigma.shallow_clone()),
            None,
        )
        .unwrap();
    assert!(max_rel_dev(&want, &s.logprob) < 1e-5);
    assert!(max_rel_dev(&want, &e.logprob) < 1e-5);
}

#[test]
fn the_one_pass_replay_has_the_gradient_of_the_step_by_step_formulation() {
    // The first layer's weight is used through three column slices (x, time, prefix): its
    // gradient must be the full-matrix one.
    let (vs, p, obs, instr, noise) = setup(LogProbMode::Joint, 6);
    let sigma = Tensor::from_slice(&[0.25f32; 6]);
    let s = p
        .sample(
            &obs,
            &instr,
            &Sigma::PerRow(sigma.shallow_clone()),
            &noise,
            None,
        )
        .unwrap();
    let vars = vs.variables();
    let watched: Vec<&Tensor> = [
        "trunk.l0.weight",
        "trunk.l0.bias",
        "trunk.l1.weight",
        "head.weight",
        "obs.l0.weight",
    ]
    .iter()
    .map(|n| &vars[*n])
    .collect();
    let grads = |loss: Tensor| {
        for w in &watched {
            let mut g = w.grad();
            if g.defined() {
                let _ = g.zero_();
            }
        }
        loss.backward();
        watched.iter().map(|w| w.grad().copy()).collect::<Vec<_>>()
    };
    let a = grads(step_by_step_logprob(&p, &obs, &instr, &s.chain, &sigma).sum(Kind::Float));
    let e = p
        .evaluate(
            &obs,
            &instr,
            &s.chain,
            &Sigma::PerRow(sigma.shallow_clone()),
            None,
        )
        .unwrap();
    let b = grads(e.logprob.sum(Kind::Float));
    for (ga, gb) in a.iter().zip(&b) {
        assert!(ga.abs().sum(Kind::Float).double_value(&[]) > 0.0);
        let d = max_rel_dev(ga, gb);
        assert!(d < 1e-4, "gradient deviation {d}");
    }
}

#[test]
fn a_rows_sample_does_not_depend_on_the_other_rows() {
    // Row 9 of a 13-row batch against the same row in a 20-row batch with other neighbours:
    // blocks are fixed-size, so its numbers are identical.
    let (_vs, p, obs, instr, noise) = setup(LogProbMode::Joint, 13);
    let sigma = Tensor::from_slice(&[0.25f32; 13]);
    let a = tch::no_grad(|| {
        p.sample(
            &obs,
            &instr,
            &Sigma::PerRow(sigma.shallow_clone()),
            &noise,
            None,
        )
        .unwrap()
    });
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let other_obs = normals(&mut rng, &[7, 6]);
    let other_noise = normals(&mut rng, &[7, 11, 8, 4]);
    // Put row 9 at position 1 of the new batch (block 0 of 8 rows).
    let idx = |t: &Tensor| t.narrow(0, 9, 1);
    let obs2 = Tensor::cat(
        &[
            other_obs.narrow(0, 0, 1),
            idx(&obs),
            other_obs.narrow(0, 1, 6),
        ],
        0,
    );
    let instr2 = Tensor::cat(
        &[instr.narrow(0, 0, 1), idx(&instr), instr.narrow(0, 0, 6)],
        0,
    );
    let noise2 = Tensor::cat(
        &[
            other_noise.narrow(0, 0, 1),
            idx(&noise),
            other_noise.narrow(0, 1, 6),
        ],
        0,
    );
    let sigma2 = Tensor::from_slice(&[0.25f32; 8]);
    let b = tch::no_grad(|| {
        p.sample(
            &obs2,
            &instr2,
            &Sigma::PerRow(sigma2.shallow_clone()),
            &noise2,
            None,
        )
        .unwrap()
    });
    assert_eq!(
        bits(&a.chain.narrow(0, 9, 1)),
        bits(&b.chain.narrow(0, 1, 1))
    );
    assert_eq!(
        bits(&a.logprob.narrow(0, 9, 1)),
        bits(&b.logprob.narrow(0, 1, 1))
    );
}

#[test]
fn single_mode_has_one_stochastic_step_per_row() {
    let (_vs, p, obs, instr, noise) = setup(LogProbMode::Single, 5);
    let sigma = Tensor::from_slice(&[0.3f32; 5]);
    let step = Tensor::from_slice(&[0i64, 3, 9, 5, 5]);
    let s = tch::no_grad(|| {
        p.sample(
            &obs,
            &instr,
            &Sigma::PerRow(sigma.shallow_clone()),
            &noise,
            Some(&step),
        )
        .unwrap()
    });
    let nonzero = s
        .step_logprob
        .ne(0.0)
        .sum_dim_intlist([1i64].as_slice(), false, Kind::Int64);
    assert_eq!(Vec::<i64>::try_from(nonzero).unwrap(), vec![1; 5]);
    let applied = s.sigma.gt(0.0).to_kind(Kind::Int64).argmax(1, false);
    assert_eq!(Vec::<i64>::try_from(applied).unwrap(), vec![0, 3, 9, 5, 5]);
    let e = p
        .replay_blocked(
            &obs,
            &instr,
            &s.chain,
            &Sigma::PerRow(sigma.shallow_clone()),
            Some(&step),
        )
        .unwrap();
    assert_eq!(bits(&s.logprob), bits(&e.logprob));
    let one_pass = p
        .evaluate(
            &obs,
            &instr,
            &s.chain,
            &Sigma::PerRow(sigma.shallow_clone()),
            Some(&step),
        )
        .unwrap();
    assert!(max_rel_dev(&s.logprob, &one_pass.logprob) < 1e-5);
    assert_eq!(
        Vec::<i64>::try_from(one_pass.step_logprob.ne(0.0).sum_dim_intlist(
            [1i64].as_slice(),
            false,
            Kind::Int64
        ))
        .unwrap(),
        vec![1; 5]
    );
    // The missing stochastic step is an error, not a silent default.
    assert!(p
        .sample(
            &obs,
            &instr,
            &Sigma::PerRow(sigma.shallow_clone()),
            &noise,
            None
        )
        .is_err());
}

#[test]
fn learned_sigma_lies_in_its_bounds_and_replays_exactly() {
    let (_vs, p, obs, instr, noise) = setup(LogProbMode::Joint, 9);
    let s = p
        .sample(&obs, &instr, &Sigma::Learned, &noise, None)
        .unwrap();
    // One σ per row, step and chunk element (C × D = 8 × 4), inside [0.10, 0.24].
    assert_eq!(s.sigma.size(), vec![9, 10, 8, 4]);
    let (lo, hi) = (
        s.sigma.min().double_value(&[]),
        s.sigma.max().double_value(&[]),
    );
    assert!(lo >= 0.10 - 1e-6 && hi <= 0.24 + 1e-6, "{lo} {hi}");
    let r = p
        .replay_blocked(&obs, &instr, &s.chain, &Sigma::Learned, None)
        .unwrap();
    assert_eq!(bits(&s.logprob), bits(&r.logprob));
    let e = p
        .evaluate(&obs, &instr, &s.chain, &Sigma::Learned, None)
        .unwrap();
    assert!(max_rel_dev(&s.logprob, &e.logprob) < 1e-5);
    assert!(max_rel_dev(&s.sigma, &e.sigma) < 1e-6);
    // The log-density reaches the noise head (it is trained through it) …
    e.logprob.sum(Kind::Float).backward();
    let g = p.noise.mlp.layers[0].weight.grad();
    assert!(g.abs().sum(Kind::Float).double_value(&[]) > 0.0);
}

/// `log N(x; m, s²)` of one element, in f64.
fn normal_logp(x: f64, m: f64, s: f64) -> f64 {
    let z = (x - m) / s;
    -0.5 * z * z - s.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln()
}

/// ReinFlow's transition by hand from the velocity net, one step and element at a time in f64:
/// mean = x − Δ·v (the Euler step, no Flow-SDE factor), std = the noise head's σ of that step and
/// element (arm R, `Sigma::Learned`) or the row's σ (`Sigma::EulerPerRow`, F and K in the ReinFlow
/// re-run); the step's log-density sums the H×d executed elements.
fn check_euler_chain(sigma: &Sigma, mode: LogProbMode, stoch: Option<&[i64]>) {
    let (_vs, p, obs, instr, noise) = setup(mode, 3);
    let step = stoch.map(Tensor::from_slice);
    let s = tch::no_grad(|| {
        p.sample(&obs, &instr, sigma, &noise, step.as_ref())
            .unwrap()
    });
    let g = Grid::new(10);
    let prefix = p.prefix(&obs, &instr);
    let head = tch::no_grad(|| p.noise.forward(&prefix));
    let std_of = |row: i64, i: i64, c: i64, j: i64| match sigma.levels() {
        Some(rows) => rows.double_value(&[row]),
        None => head.double_value(&[row, i, c, j]),
    };
    let (h, d) = (5, 3);
    for i in 0..10i64 {
        let x = s.chain.select(1, i);
        let t = Tensor::full([3], g.t(i as usize), (Kind::Float, Device::Cpu));
        let (v, _) = tch::no_grad(|| p.net.forward(&x, &t, &prefix));
        for row in 0..3i64 {
            let stochastic = stoch.is_none_or(|st| st[row as usize] == i);
            let mut lp = 0.0;
            for c in 0..8i64 {
                for j in 0..4i64 {
                    let at = [row, c, j];
                    let mean = x.double_value(&at) - 0.1 * v.double_value(&at);
                    let std = if stochastic {
                        std_of(row, i, c, j)
                    } else {
                        0.0
                    };
                    let next = mean + std * noise.double_value(&[row, i + 1, c, j]);
                    let got = s.chain.double_value(&[row, i + 1, c, j]);
                    assert!(
                        (got - next).abs() < 1e-4,
                        "step {i} {at:?}: {got} vs {next}"
                    );
                    // The record: per element under the head, the row's level per step else.
                    let rec = if sigma.is_learned() {
                        s.sigma.double_value(&[row, i, c, j])
                    } else {
                        s.sigma.double_value(&[row, i])
                    };
                    assert!((rec - std).abs() < 1e-7);
                    if stochastic && c < h && j < d {
                        lp += normal_logp(got, mean, std);
                    }
                }
            }
            let rec = s.step_logprob.double_value(&[row, i]);
            assert!(
                (rec - lp).abs() < 2e-3 * lp.abs().max(1.0),
                "step {i}: {rec} vs {lp}"
            );
        }
    }
    // Both replays read the stored chain under the same transition.
    let r = p
        .replay_blocked(&obs, &instr, &s.chain, sigma, step.as_ref())
        .unwrap();
    assert_eq!(bits(&s.logprob), bits(&r.logprob));
    let e = p
        .evaluate(&obs, &instr, &s.chain, sigma, step.as_ref())
        .unwrap();
    assert!(max_rel_dev(&s.logprob, &e.logprob) < 1e-5);
}

#[test]
fn the_learned_transition_is_the_euler_step_with_the_heads_std_per_element() {
    check_euler_chain(&Sigma::Learned, LogProbMode::Joint, None);
}

#[test]
fn single_mode_under_the_learned_head_has_one_stochastic_step_and_euler_steps_elsewhere() {
    check_euler_chain(&Sigma::Learned, LogProbMode::Single, Some(&[0, 4, 9]));
}

#[test]
fn a_constant_sigma_on_the_euler_transition_is_the_euler_step_with_that_std() {
    let rows = Sigma::EulerPerRow(Tensor::from_slice(&[0.15f32, 0.1, 0.24]));
    check_euler_chain(&rows, LogProbMode::Joint, None);
    check_euler_chain(&rows, LogProbMode::Single, Some(&[9, 0, 3]));
}

#[test]
fn the_same_sigma_on_the_two_transitions_gives_different_chains() {
    // The Flow-SDE level is scaled per step and shifts the mean; the Euler std is not.
    let (_vs, p, obs, instr, noise) = setup(LogProbMode::Joint, 3);
    let levels = Tensor::from_slice(&[0.2f32; 3]);
    let sde = p
        .sample(
            &obs,
            &instr,
            &Sigma::PerRow(levels.shallow_clone()),
            &noise,
            None,
        )
        .unwrap();
    let euler = p
        .sample(&obs, &instr, &Sigma::EulerPerRow(levels), &noise, None)
        .unwrap();
    assert!(max_rel_dev(&sde.chain, &euler.chain) > 1e-3);
    assert_eq!(
        sde.chain.select(1, 0).size(),
        euler.chain.select(1, 0).size()
    );
    assert_eq!(
        bits(&sde.chain.select(1, 0)),
        bits(&euler.chain.select(1, 0))
    );
}

#[test]
fn the_value_loss_sends_no_gradient_into_the_policy() {
    let (_vs, p, obs, instr, noise) = setup(LogProbMode::Joint, 4);
    let sigma = Tensor::from_slice(&[0.25f32; 4]);
    let e = p
        .evaluate(
            &obs,
            &instr,
            &noise,
            &Sigma::PerRow(sigma.shallow_clone()),
            None,
        )
        .unwrap();
    e.value.square().sum(Kind::Float).backward();
    for l in p.obs_enc.layers.iter() {
        assert!(
            !l.weight.grad().defined()
                || l.weight.grad().abs().sum(Kind::Float).double_value(&[]) == 0.0
        );
    }
    let vg = p.value.mlp.layers[0].weight.grad();
    assert!(vg.abs().sum(Kind::Float).double_value(&[]) > 0.0);
}

#[test]
fn initialisation_is_a_pure_function_of_the_seed() {
    let make = |seed| {
        let vs = nn::VarStore::new(Device::Cpu);
        let _p = FlowPolicy::new(
            &vs.root(),
            &cfg(LogProbMode::Joint),
            &mut ChaCha8Rng::seed_from_u64(seed),
        )
        .unwrap();
        let mut v: Vec<(String, Vec<u32>)> = vs
            .variables()
            .into_iter()
            .map(|(k, t)| (k, bits(&t)))
            .collect();
        v.sort();
        v
    };
    assert_eq!(make(3), make(3));
    assert_ne!(make(3), make(4));
}

#[test]
fn bad_shapes_are_errors_naming_the_op() {
    let (_vs, p, obs, instr, _noise) = setup(LogProbMode::Joint, 4);
    let sigma = Tensor::from_slice(&[0.25f32; 4]);
    let wrong = Tensor::zeros([4, 11, 8, 3], (Kind::Float, Device::Cpu));
    let err = p
        .sample(
            &obs,
            &instr,
            &Sigma::PerRow(sigma.shallow_clone()),
            &wrong,
            None,
        )
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("sample noise") && err.contains("[4, 11, 8, 3]"),
        "{err}"
    );
}

#[test]
fn the_chunk_policy_trait_is_the_mlp_policy_bit_for_bit() {
    use policy::{ChunkPolicy, Observation};
    let (_vs, p, obs, instr, noise) = setup(LogProbMode::Joint, 5);
    let o = Observation::state_instr(&obs, &instr);
    let sigma = Sigma::per_row(&[0.2f32, 0.1, 0.3, 0.25, 0.15]);
    let a = p.sample(&obs, &instr, &sigma, &noise, None).unwrap();
    let b = ChunkPolicy::sample(&p, &o, &sigma, &noise, None).unwrap();
    assert_eq!(bits(&a.chain), bits(&b.chain));
    assert_eq!(bits(&a.logprob), bits(&b.logprob));
    let ea = p.evaluate(&obs, &instr, &a.chain, &sigma, None).unwrap();
    let eb = ChunkPolicy::evaluate(&p, &o, &a.chain, &sigma, None).unwrap();
    assert_eq!(bits(&ea.logprob), bits(&eb.logprob));
    assert_eq!(bits(&ea.value), bits(&eb.value));
    let g = ChunkPolicy::geometry(&p);
    assert_eq!(g.chain_shape(5), [5, 11, 8, 4]);
    assert_eq!(g.feature_dim, 64);
    // Rows 1..3 of the observation are a micro-batch of both parts.
    let part = o.narrow(1, 2);
    assert_eq!(bits(&part.state), bits(&obs.narrow(0, 1, 2)));
    // Without instruction embeddings the MLP policy says what it needs.
    let bare = Observation {
        instr: None,
        ..Observation::state_instr(&obs, &instr)
    };
    let err = ChunkPolicy::sample(&p, &bare, &sigma, &noise, None).unwrap_err();
    assert!(err.to_string().contains("instruction"), "{err}");
}

#[test]
fn packed_sampler_weights_replay_bit_for_bit_at_the_default_geometry() {
    // The sampler packs the MLP's weights once per call (policy::packed) where that gives
    // libtorch's numbers; at the run defaults (16-row blocks, width 256, depth 3) the chain it
    // records must replay exactly through libtorch's own pass, in fp32 at 1 and 2 threads.
    for threads in [1, 2] {
        tch::set_num_threads(threads);
        let vs = nn::VarStore::new(Device::Cpu);
        let c = PolicyConfig {
            obs_dim: 6,
            act_dim: 3,
            ..PolicyConfig::default()
        };
        let p = FlowPolicy::new(&vs.root(), &c, &mut ChaCha8Rng::seed_from_u64(3)).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let b = 21;
        let obs = normals(&mut rng, &[b, 6]);
        let words: Vec<String> = (0..b).map(|i| format!("task {}", i % 4)).collect();
        let instr = p.encode_instructions(&words);
        let noise = normals(&mut rng, &[b, 11, 8, 4]);
        let sigma = Sigma::PerRow(Tensor::from_slice(&vec![0.25f32; b as usize]));
        let s = p.sample(&obs, &instr, &sigma, &noise, None).unwrap();
        let e = p
            .replay_blocked(&obs, &instr, &s.chain, &sigma, None)
            .unwrap();
        assert_eq!(
            bits(&s.step_logprob),
            bits(&e.step_logprob),
            "threads {threads}"
        );
        assert_eq!(bits(&s.features), bits(&e.features), "threads {threads}");
    }
    tch::set_num_threads(1);
}
