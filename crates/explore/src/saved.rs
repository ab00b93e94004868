//! Small helpers for the controller's checkpoint tensors: scalars and vectors as named tensors
//! and back, and copying saved values into live variables.

use std::collections::HashMap;

use policy::layers::Mlp;
use tch::{Kind, Tensor};

use crate::arm::ArmError;

pub(crate) const ARM: &str = "K";

pub(crate) fn missing(name: &str) -> ArmError {
    ArmError::State {
        arm: ARM,
        name: name.to_string(),
    }
}

pub(crate) fn f64s(v: &[f64]) -> Tensor {
    Tensor::from_slice(v)
}

pub(crate) fn i64s(v: &[i64]) -> Tensor {
    Tensor::from_slice(v)
}

pub(crate) fn get<'a>(
    map: &'a HashMap<String, Tensor>,
    name: &str,
) -> Result<&'a Tensor, ArmError> {
    map.get(name).ok_or_else(|| missing(name))
}

pub(crate) fn read_f64(map: &HashMap<String, Tensor>, name: &str) -> Result<Vec<f64>, ArmError> {
    let t = get(map, name)?;
    if t.kind() != Kind::Double {
        return Err(missing(name));
    }
    Vec::<f64>::try_from(t.flatten(0, -1)).map_err(|_| missing(name))
}

pub(crate) fn read_i64(map: &HashMap<String, Tensor>, name: &str) -> Result<Vec<i64>, ArmError> {
    let t = get(map, name)?;
    if t.kind() != Kind::Int64 {
        return Err(missing(name));
    }
    Vec::<i64>::try_from(t.flatten(0, -1)).map_err(|_| missing(name))
}

/// `(name, variable)` pairs of an MLP's layers: `<prefix>.l<i>.weight` and `.bias`.
pub(crate) fn mlp_params(prefix: &str, mlp: &Mlp) -> Vec<(String, Tensor)> {
    let sep = if prefix.is_empty() { "" } else { "." };
    mlp.layers
        .iter()
        .enumerate()
        .flat_map(|(i, l)| {
            [
                (
                    format!("{prefix}{sep}l{i}.weight"),
                    l.weight.shallow_clone(),
                ),
                (format!("{prefix}{sep}l{i}.bias"), l.bias.shallow_clone()),
            ]
        })
        .collect()
}

/// Copies `<prefix>.l<i>.*` from `model` into the MLP's variables.
pub(crate) fn load_mlp(
    mlp: &mut Mlp,
    prefix: &str,
    model: &HashMap<String, Tensor>,
) -> Result<(), ArmError> {
    for (name, mut var) in mlp_params(prefix, mlp) {
        let src = get(model, &name)?;
        if src.size() != var.size() {
            return Err(missing(&name));
        }
        tch::no_grad(|| var.copy_(&src.to_kind(var.kind())));
    }
    Ok(())
}

/// Every tensor of `expected` must be in `got` with the same kind, and the same shape unless its
/// name is in `any_len` (then rank 1 of any length); and `got` may hold no other `controller.*`
/// tensor (a checkpoint of another ensemble size or network shape). Checked before anything is
/// loaded, so a failed load leaves the controller as it was.
pub(crate) fn check_all(
    expected: &[(String, Tensor)],
    got: &HashMap<String, Tensor>,
    any_len: &[&str],
) -> Result<(), ArmError> {
    let names: std::collections::HashSet<&str> = expected.iter().map(|(n, _)| n.as_str()).collect();
    let mut extra: Vec<&String> = got
        .keys()
        .filter(|n| n.starts_with("controller.") && !names.contains(n.as_str()))
        .collect();
    extra.sort();
    if let Some(n) = extra.first() {
        return Err(ArmError::Other {
            arm: ARM,
            reason: format!(
                "load: {n} is not a tensor of this controller (its configuration differs from the checkpoint's)"
            ),
        });
    }
    for (name, t) in expected {
        let g = get(got, name)?;
        let shape_ok = if any_len.contains(&name.as_str()) {
            g.dim() == 1
        } else {
            g.size() == t.size()
        };
        if g.kind() != t.kind() || !shape_ok {
            return Err(missing(name));
        }
    }
    Ok(())
}
