//! What arm K adds to a rollout: one `observe` over 14 slots against the policy's own sample of
//! the same 14 rows (default geometry), and one `update` over an iteration's 2044 samples.
//! Prints the times and the ratio to the policy sample, measured in this process.
//!
//! `cargo bench -p explore --bench controller`

use std::time::Instant;

use explore::{Arm, Controller, ControllerConfig, StepView, UpdateView};
use policy::{FlowPolicy, PolicyConfig, Sigma};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use tch::{nn, Device, Tensor};

fn normals(rng: &mut ChaCha8Rng, shape: &[i64]) -> Tensor {
    let n: i64 = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| StandardNormal.sample(rng)).collect();
    Tensor::from_slice(&v).view(shape)
}

/// Median seconds of `reps` runs of `f`.
fn median(reps: usize, mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(|a, b| a.total_cmp(b));
    t[reps / 2]
}

fn main() {
    tch::set_num_threads(1);
    let (slots, samples) = (14i64, 2044i64);
    let pcfg = PolicyConfig {
        obs_dim: 24,
        act_dim: 4,
        ..PolicyConfig::default()
    };
    let vs = nn::VarStore::new(Device::Cpu);
    let p = FlowPolicy::new(&vs.root(), &pcfg, &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let obs = normals(&mut rng, &[slots, 24]);
    let words: Vec<String> = (0..slots).map(|i| format!("instruction {i}")).collect();
    let instr = p.encode_instructions(&words);
    let sigma = Tensor::from_slice(&vec![0.3f32; slots as usize]);
    let shape = [
        slots,
        pcfg.denoise_steps as i64 + 1,
        pcfg.chunk as i64,
        pcfg.pad_dim as i64,
    ];
    let noise = normals(&mut rng, &shape);
    let sample = || {
        tch::no_grad(|| {
            p.sample(
                &obs,
                &instr,
                &Sigma::PerRow(sigma.shallow_clone()),
                &noise,
                None,
            )
            .unwrap()
        })
    };
    let s = sample();
    let t_policy = median(51, || {
        let _ = sample();
    });

    let cfg = ControllerConfig::default();
    let mut c = Controller::new(&cfg, pcfg.hidden, &pcfg.value_hidden, 3).unwrap();
    c.begin_buffer(0, slots as usize);
    let t_observe = median(201, || {
        c.observe(StepView {
            features: &s.features,
            values: &s.value,
        })
        .unwrap();
    });
    let feats = normals(&mut rng, &[samples, pcfg.hidden as i64]);
    let returns = normals(&mut rng, &[samples]);
    let t_update = median(5, || {
        c.update(UpdateView {
            iteration: 0,
            features: &feats,
            returns: &returns,
        })
        .unwrap();
    });
    println!(
        "policy sample ({slots} rows, K={}): {:.1} µs",
        pcfg.denoise_steps,
        t_policy * 1e6
    );
    println!(
        "controller observe ({slots} slots, F={}, {} heads): {:.1} µs  ratio to policy sample {:.3}",
        pcfg.hidden,
        cfg.ensemble_size,
        t_observe * 1e6,
        t_observe / t_policy
    );
    println!(
        "controller update ({samples} samples: {} predictor steps, {} epochs × {} heads): {:.1} ms",
        cfg.predictor_steps,
        cfg.ensemble_epochs,
        cfg.ensemble_size,
        t_update * 1e3
    );
}
