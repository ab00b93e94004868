//! `flowgate policy sample`'s work: named input tensors → preprocessed inputs, intermediates
//! and the chunk, under the names of the LeRobot fixture (docs/smolvla.md), so that a file
//! LeRobot wrote can be compared name by name.

use std::collections::{BTreeMap, HashMap};

use tch::{Kind, Tensor};

use crate::error::{invalid, Result};
use crate::flow::sample_ode;
use crate::pipeline::{Loaded, RawObs};

/// The camera's short name: `observation.images.top` → `top`.
pub fn short_camera(name: &str) -> &str {
    name.strip_prefix("observation.images.").unwrap_or(name)
}

fn image(t: &Tensor) -> Tensor {
    if t.kind() == Kind::Uint8 {
        t.to_kind(Kind::Float) / 255.0
    } else {
        t.to_kind(Kind::Float)
    }
}

/// Reads `image.<camera>` ([B, 3, H, W], float in [0, 1] or uint8), optional
/// `image_mask.<camera>` ([B]), `state` ([B, state_dim], raw), `noise` ([B, C, D]), and
/// `lang_tokens` + `lang_masks` ([B, L]) or the `tasks` metadata (a JSON list of strings).
pub fn raw_inputs(
    loaded: &Loaded,
    t: &HashMap<String, Tensor>,
    meta: &BTreeMap<String, String>,
) -> Result<(RawObs, Tensor)> {
    let get = |k: &str| t.get(k).map(|x| x.shallow_clone());
    let mut raw = RawObs::default();
    for cam in &loaded.processors.io.cameras {
        let short = short_camera(cam);
        if let Some(img) = get(&format!("image.{short}")) {
            let mask = get(&format!("image_mask.{short}")).map(|m| m.to_kind(Kind::Bool));
            raw.images.insert(cam.clone(), (image(&img), mask));
        }
    }
    raw.state = Some(get("state").ok_or_else(|| invalid("inputs", "no tensor `state`"))?);
    raw.tokens = match (get("lang_tokens"), get("lang_masks")) {
        (Some(ids), Some(m)) => Some((ids, m)),
        (None, None) => None,
        _ => return Err(invalid("inputs", "lang_tokens and lang_masks go together")),
    };
    if raw.tokens.is_none() {
        let tasks = meta.get("tasks").ok_or_else(|| {
            invalid(
                "inputs",
                "neither lang_tokens/lang_masks nor a `tasks` metadata entry",
            )
        })?;
        raw.tasks = Some(serde_json::from_str(tasks).map_err(|e| {
            invalid(
                "inputs",
                format!("metadata `tasks` is not a JSON list of strings: {e}"),
            )
        })?);
    }
    let noise =
        get("noise").ok_or_else(|| invalid("inputs", "no tensor `noise` (the initial noise)"))?;
    Ok((raw, noise.to_kind(Kind::Float)))
}

/// Runs the loaded policy on the inputs; returns every output tensor by name.
pub fn run(
    loaded: &Loaded,
    t: &HashMap<String, Tensor>,
    meta: &BTreeMap<String, String>,
) -> Result<Vec<(String, Tensor)>> {
    let (raw, noise) = raw_inputs(loaded, t, meta)?;
    let m = &loaded.model;
    let inp = loaded.processors.prepare(&raw)?;
    let mut out: Vec<(String, Tensor)> = Vec::new();
    tch::no_grad(|| -> Result<()> {
        for (i, (img, mask)) in inp.images.iter().zip(&inp.image_masks).enumerate() {
            out.push((format!("in.image.{i}"), img.shallow_clone()));
            out.push((format!("in.image_mask.{i}"), mask.to_kind(Kind::Uint8)));
            let v = m.vision.forward(img)?;
            out.push((format!("connector.{i}"), m.connector.forward(&v)?));
            out.push((format!("vision.{i}"), v));
        }
        out.push(("in.lang_tokens".into(), inp.lang_tokens.shallow_clone()));
        out.push(("in.lang_masks".into(), inp.lang_masks.to_kind(Kind::Uint8)));
        out.push(("in.state".into(), inp.state.shallow_clone()));
        let pre = m.embed_prefix(&inp)?;
        let cache = m.encode_embedded(&pre)?;
        out.push(("prefix.embs".into(), pre.embs.shallow_clone()));
        out.push((
            "prefix.pad_masks".into(),
            pre.pad_masks.to_kind(Kind::Uint8),
        ));
        out.push((
            "prefix.att_masks".into(),
            pre.att_masks.to_kind(Kind::Uint8),
        ));
        out.push(("prefix.pooled".into(), cache.pooled.shallow_clone()));
        for (i, (k, v)) in cache.keys.iter().zip(&cache.values).enumerate() {
            out.push((format!("cache.{i}.k"), k.shallow_clone()));
            out.push((format!("cache.{i}.v"), v.shallow_clone()));
        }
        let traj = sample_ode(m, &cache, &noise, m.cfg.num_steps)?;
        let actions = traj.actions();
        out.push((
            "actions.unnormalized".into(),
            loaded.processors.unnormalize_actions(&actions)?,
        ));
        out.push(("actions".into(), actions));
        out.push(("expert.hidden".into(), traj.hidden.shallow_clone()));
        out.push(("traj.x".into(), traj.xs));
        out.push(("traj.v".into(), traj.vs));
        Ok(())
    })?;
    out.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(out
        .into_iter()
        .map(|(n, t)| {
            (
                n,
                t.to_kind(if t.is_floating_point() {
                    Kind::Float
                } else {
                    t.kind()
                })
                .contiguous(),
            )
        })
        .collect())
}
