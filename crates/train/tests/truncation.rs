//! Truncation compensation inside a real rollout: at a time-limit truncation the step's reward
//! gets exactly γ·V(final observation), with V from the sample the collector draws at that
//! observation, and no other slot's reward changes; the buffer flags the truncated steps and the
//! episode counts add up.

use envs::{BuiltinConfig, BuiltinSuite, StepOut, Suite};
use policy::optim::Precision;
use policy::Sigma;
use tch::Tensor;
use train::agent::{Cond, ObsRows};
use train::model::PolicyModel;
use train::rng;
use train::rollout::{sample_rows, Collector, EpisodeStats};
use train::trainer::slot_tasks;

const SIGMA: f64 = 0.25;
const GAMMA: f64 = 0.9;
/// Env steps slots 0–3 take before collection: they reach the time limit one chunk step before
/// slots 4–7.
const HEAD_START: usize = 7;

fn suite() -> BuiltinSuite {
    BuiltinSuite::new(BuiltinConfig {
        horizon: 20,
        ..Default::default()
    })
    .unwrap()
}

fn model(suite: &BuiltinSuite) -> PolicyModel {
    let spec = suite.spec();
    let cfg = policy::PolicyConfig {
        obs_dim: spec.obs_dim,
        act_dim: spec.act_dim,
        hidden: 32,
        depth: 2,
        prefix_dim: 16,
        value_hidden: vec![16, 8],
        block_rows: 8,
        ..Default::default()
    };
    PolicyModel::new(&cfg, Precision::Fp32, 11).unwrap()
}

/// A fresh collector whose slots 0–3 have taken `HEAD_START` zero actions.
fn collector(suite: &BuiltinSuite) -> Collector {
    let spec = suite.spec();
    let mut c = Collector::new(
        suite,
        slot_tasks(spec.tasks.len(), 1),
        7,
        rng::stream(3, "rollout", 0),
    )
    .unwrap();
    let zero = vec![0f32; spec.act_dim];
    let mut out = [StepOut::default()];
    for slot in 0..4 {
        for _ in 0..HEAD_START {
            c.env.step(&[slot], &zero, &mut out).unwrap();
            assert!(!out[0].done());
            c.tracks[slot].actions.extend_from_slice(&zero);
        }
    }
    c
}

fn observe_all(c: &Collector, od: usize) -> Tensor {
    let n = c.slot_tasks.len();
    let mut buf = vec![0f32; n * od];
    for s in 0..n {
        c.env.observe(s, &mut buf[s * od..(s + 1) * od]).unwrap();
    }
    Tensor::from_slice(&buf).view([n as i64, od as i64])
}

#[test]
fn time_limit_truncation_adds_exactly_gamma_times_the_final_value() {
    let suite = suite();
    let spec = suite.spec().clone();
    let model = model(&suite);
    let instructions: Vec<String> = spec.tasks.iter().map(|t| t.instruction.clone()).collect();
    let table = model.policy.encode_instructions(&instructions);
    let pc = model.policy.cfg.clone();
    let (n, od, ad) = (spec.tasks.len(), spec.obs_dim, spec.act_dim);
    // Slots 0–3 reach env step 20 in chunk step t1; slots 4–7 one chunk step later.
    let t1 = (spec.horizon - HEAD_START).div_ceil(pc.exec_steps) - 1;
    assert!(
        !(spec.horizon - HEAD_START).is_multiple_of(pc.exec_steps)
            && spec.horizon.is_multiple_of(pc.exec_steps)
    );

    // The collector under test: with compensation, t1 + 2 steps.
    let mut on = collector(&suite);
    let mut stats = EpisodeStats::default();
    let buf = on
        .collect(
            &model,
            &Cond::instr(&table),
            &mut explore::Fixed::new(SIGMA),
            0,
            t1 + 2,
            GAMMA,
            true,
            &mut stats,
        )
        .unwrap();

    // The reference: t1 steps without compensation (no episode ends in them), then chunk step t1
    // by hand. A sample's draws depend only on its row count: step t1's sample comes after t1
    // draws of n rows, and the compensation's after t1 + 1 (where the reference's stream is after
    // its t1 steps and their bootstrap).
    let mut reference = collector(&suite);
    let mut ref_stats = EpisodeStats::default();
    let early = reference
        .collect(
            &model,
            &Cond::instr(&table),
            &mut explore::Fixed::new(SIGMA),
            0,
            t1,
            GAMMA,
            false,
            &mut ref_stats,
        )
        .unwrap();
    assert_eq!(ref_stats.finished, 0);
    assert_eq!(early.rewards, buf.rewards[..t1].to_vec());
    let mut r = rng::stream(3, "rollout", 0);
    for _ in 0..t1 {
        let _ = rng::normal_tensor(
            &mut r,
            &[
                n as i64,
                pc.denoise_steps as i64 + 1,
                pc.chunk as i64,
                pc.pad_dim as i64,
            ],
        );
    }
    let plan = Sigma::constant(SIGMA as f32, n);
    let idx: Vec<i64> = (0..n as i64).collect();
    let instr = table.index_select(0, &Tensor::from_slice(&idx));
    let obs = observe_all(&reference, od);
    let (sample, _) = sample_rows(
        &model,
        &ObsRows::state_instr(&obs, &instr),
        &[],
        &plan,
        &mut r,
    )
    .unwrap();
    assert_eq!(rng::state_of(&r), rng::state_of(&reference.rng));
    let action = Vec::<f32>::try_from(sample.action().contiguous().view([-1])).unwrap();
    let mut raw = vec![0f32; n];
    let mut ended: Vec<Option<StepOut>> = vec![None; n];
    let mut out = [StepOut::default()];
    for s in 0..n {
        for h in 0..pc.exec_steps {
            let base = (s * pc.chunk + h) * pc.pad_dim;
            let a: Vec<f32> = action[base..base + ad]
                .iter()
                .map(|x| x.clamp(-1.0, 1.0))
                .collect();
            reference.env.step(&[s], &a, &mut out).unwrap();
            raw[s] += out[0].reward as f32;
            if out[0].done() {
                ended[s] = Some(out[0]);
                break;
            }
        }
    }
    let truncated: Vec<usize> = (0..n)
        .filter(|&s| ended[s].is_some_and(|o| o.truncated && !o.failed && !o.env_terminal))
        .collect();
    assert_eq!(
        truncated,
        vec![0, 1, 2, 3],
        "only the head-start slots end in step {t1}"
    );
    let rows = Tensor::from_slice(&truncated.iter().map(|&s| s as i64).collect::<Vec<_>>());
    let final_obs = observe_all(&reference, od).index_select(0, &rows);
    let (fs, _) = sample_rows(
        &model,
        &ObsRows::state_instr(&final_obs, &instr.index_select(0, &rows)),
        &[],
        &Sigma::constant(SIGMA as f32, truncated.len()),
        &mut r,
    )
    .unwrap();
    let v = Vec::<f32>::try_from(&fs.value).unwrap();

    for (s, &raw) in raw.iter().enumerate() {
        let want = match truncated.iter().position(|&x| x == s) {
            Some(j) => raw + (GAMMA * v[j] as f64) as f32,
            None => raw,
        };
        assert_eq!(buf.rewards[t1][s], want, "slot {s} at step {t1}");
        assert_eq!(
            buf.truncated[t1][s],
            truncated.contains(&s),
            "flag of slot {s}"
        );
        assert_eq!(buf.dones[t1][s], truncated.contains(&s), "done of slot {s}");
    }
    assert!(
        v.iter().any(|&x| x != 0.0),
        "a zero value would prove nothing"
    );
    // One chunk step later the other slots reach their time limit.
    assert_eq!(
        buf.truncated[t1 + 1],
        (0..n).map(|s| s >= 4).collect::<Vec<_>>()
    );
    // Every flagged step is done; the counts add up.
    let flags: usize = buf.truncated.iter().flatten().filter(|&&f| f).count();
    assert!(buf
        .truncated
        .iter()
        .flatten()
        .zip(buf.dones.iter().flatten())
        .all(|(&t, &d)| !t || d));
    assert_eq!(stats.truncated, flags);
    assert_eq!(stats.truncated, n);
    assert_eq!(
        stats.finished,
        stats.successes + stats.truncated + stats.failed + stats.env_terminal
    );
}
