//! From rollout buffers to the update batch: GAE per buffer (paper §3.2), then every per-sample
//! tensor flattened buffer-major, then step, then slot.

use policy::{LogProbMode, Sigma};
use tch::Tensor;

use crate::agent::Cond;
use crate::config::PpoConfig;
use crate::error::Result;
use crate::ppo::{self, Batch};
use crate::rollout::BufferData;

/// The update batch of an iteration's buffers, with GAE advantages and returns.
pub fn gae_batch(buffers: &[BufferData], cfg: &PpoConfig, mode: LogProbMode) -> Result<Batch> {
    let mut adv_all = Vec::new();
    let mut ret_all = Vec::new();
    for b in buffers {
        let values: Vec<Vec<f32>> = b
            .value
            .iter()
            .map(|v| Vec::<f32>::try_from(v).expect("f32"))
            .collect();
        let (adv, ret) = ppo::gae(
            &b.rewards,
            &values,
            &b.dones,
            &b.last_values,
            cfg.gamma,
            cfg.gae_lambda,
        );
        adv_all.extend(adv.into_iter().flatten());
        ret_all.extend(ret.into_iter().flatten());
    }
    let steps = buffers[0].obs.len() as i64;
    let cond = Cond::cat(
        &buffers
            .iter()
            .map(|b| b.slot_cond.repeat(steps))
            .collect::<Vec<_>>(),
    );
    let images = (!buffers[0].images.is_empty()).then(|| cat(buffers, |b| &b.images));
    let sigma: Vec<Sigma> = buffers
        .iter()
        .flat_map(|b| b.sigma.iter().cloned())
        .collect();
    Ok(Batch {
        obs: cat(buffers, |b| &b.obs),
        images,
        cond,
        cameras: buffers[0].cameras.clone(),
        chain: cat(buffers, |b| &b.chain),
        sigma: Sigma::cat(&sigma)?,
        stoch_step: (mode == LogProbMode::Single).then(|| cat(buffers, |b| &b.stoch_step)),
        old_logprob: cat(buffers, |b| &b.logprob),
        old_value: cat(buffers, |b| &b.value),
        advantages: Tensor::from_slice(&adv_all),
        returns: Tensor::from_slice(&ret_all),
    })
}

/// The controller features of every sample, in batch order.
pub fn features(buffers: &[BufferData]) -> Tensor {
    cat(buffers, |b| &b.features)
}

/// One per-step tensor of every buffer, joined in batch order.
fn cat(buffers: &[BufferData], f: impl Fn(&BufferData) -> &Vec<Tensor>) -> Tensor {
    Tensor::cat(
        &buffers
            .iter()
            .map(|b| Tensor::cat(f(b), 0))
            .collect::<Vec<_>>(),
        0,
    )
}
