//! safetensors I/O for named tensors. Names are the VarStore paths (`trunk.l0.weight`, …),
//! stable across versions and documented in docs/checkpoints.md; PyTorch's `safetensors` reads
//! the files as they are.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};

use safetensors::tensor::{Dtype, SafeTensors, View};
use tch::{Kind, Tensor};

use crate::error::{PolicyError, Result};

/// Named tensors, sorted by name.
pub type Named = Vec<(String, Tensor)>;

/// One tensor as raw little-endian bytes, ready for safetensors.
pub struct TensorBytes {
    dtype: Dtype,
    shape: Vec<usize>,
    data: Vec<u8>,
}

impl View for &TensorBytes {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.data)
    }
    fn data_len(&self) -> usize {
        self.data.len()
    }
}

fn dtype_of(kind: Kind) -> Option<Dtype> {
    Some(match kind {
        Kind::Float => Dtype::F32,
        Kind::BFloat16 => Dtype::BF16,
        Kind::Half => Dtype::F16,
        Kind::Double => Dtype::F64,
        Kind::Int64 => Dtype::I64,
        Kind::Int => Dtype::I32,
        Kind::Uint8 => Dtype::U8,
        _ => return None,
    })
}

fn kind_of(dtype: Dtype) -> Option<Kind> {
    Some(match dtype {
        Dtype::F32 => Kind::Float,
        Dtype::BF16 => Kind::BFloat16,
        Dtype::F16 => Kind::Half,
        Dtype::F64 => Kind::Double,
        Dtype::I64 => Kind::Int64,
        Dtype::I32 => Kind::Int,
        Dtype::U8 => Kind::Uint8,
        _ => return None,
    })
}

/// Copies a tensor's contents (on CPU, contiguous) into bytes.
pub fn tensor_bytes(name: &str, t: &Tensor) -> Result<TensorBytes> {
    let kind = t.kind();
    let dtype = dtype_of(kind).ok_or_else(|| PolicyError::Invalid {
        op: "serialize",
        reason: format!("{name}: unsupported kind {kind:?}"),
    })?;
    let t = t.detach().to_device(tch::Device::Cpu).contiguous();
    let numel = t.numel();
    let mut data = vec![0u8; numel * kind.elt_size_in_bytes()];
    t.copy_data_u8(&mut data, numel);
    Ok(TensorBytes {
        dtype,
        shape: t.size().iter().map(|&d| d as usize).collect(),
        data,
    })
}

/// Serializes named tensors (sorted by name) with string metadata.
pub fn serialize(
    named: &[(String, Tensor)],
    metadata: &BTreeMap<String, String>,
) -> Result<Vec<u8>> {
    let bytes: Vec<(String, TensorBytes)> = named
        .iter()
        .map(|(n, t)| Ok((n.clone(), tensor_bytes(n, t)?)))
        .collect::<Result<_>>()?;
    let meta: HashMap<String, String> = metadata
        .iter()
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    let raw = safetensors::serialize(bytes.iter().map(|(n, b)| (n.as_str(), b)), Some(meta))
        .map_err(|e| PolicyError::Invalid {
            op: "serialize",
            reason: e.to_string(),
        })?;
    Ok(canonical_header(raw))
}

/// Rewrites the header of a safetensors buffer with every object's keys sorted. The
/// `safetensors` crate keeps metadata in a `HashMap`, whose order varies between processes;
/// sorting makes the same tensors and metadata give the same bytes on disk.
pub fn canonical_header(raw: Vec<u8>) -> Vec<u8> {
    fn write(v: &serde_json::Value, out: &mut String) {
        match v {
            serde_json::Value::Object(m) => {
                let mut keys: Vec<&String> = m.keys().collect();
                keys.sort();
                out.push('{');
                for (i, k) in keys.iter().enumerate() {
                    if i > 0 {
                        out.push(',');
                    }
                    out.push_str(&serde_json::to_string(k).expect("string"));
                    out.push(':');
                    write(&m[*k], out);
                }
                out.push('}');
            }
            other => out.push_str(&serde_json::to_string(other).expect("value")),
        }
    }
    let n = u64::from_le_bytes(raw[..8].try_into().expect("8-byte length")) as usize;
    let header: serde_json::Value =
        serde_json::from_slice(&raw[8..8 + n]).expect("safetensors wrote valid JSON");
    let mut text = String::new();
    write(&header, &mut text);
    // The data section starts on an 8-byte boundary; safetensors pads the header with spaces.
    while !(8 + text.len()).is_multiple_of(8) {
        text.push(' ');
    }
    let mut out = Vec::with_capacity(raw.len());
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(text.as_bytes());
    out.extend_from_slice(&raw[8 + n..]);
    out
}

/// Reads every tensor of a safetensors buffer; `file` names the source in errors.
pub fn deserialize(bytes: &[u8], file: &str) -> Result<(Named, BTreeMap<String, String>)> {
    let bad = |reason: String| PolicyError::Weights {
        file: file.to_string(),
        reason,
    };
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| bad(e.to_string()))?;
    let meta: BTreeMap<String, String> = header
        .metadata()
        .clone()
        .unwrap_or_default()
        .into_iter()
        .collect();
    let st = SafeTensors::deserialize(bytes).map_err(|e| bad(e.to_string()))?;
    let mut out = Vec::new();
    for (name, view) in st.tensors() {
        let kind = kind_of(view.dtype())
            .ok_or_else(|| bad(format!("{name}: unsupported dtype {:?}", view.dtype())))?;
        let shape: Vec<i64> = view.shape().iter().map(|&d| d as i64).collect();
        let t = Tensor::f_from_data_size(view.data(), &shape, kind)
            .map_err(|e| bad(format!("{name}: {e}")))?;
        out.push((name, t));
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    Ok((out, meta))
}

/// All variables of a VarStore, sorted by name.
pub fn named_variables(vs: &tch::nn::VarStore) -> Vec<(String, Tensor)> {
    let mut v: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

fn is_float(kind: Kind) -> bool {
    matches!(
        kind,
        Kind::Float | Kind::BFloat16 | Kind::Half | Kind::Double
    )
}

/// Copies `named` into the variables of `vs` (casting between float kinds), requiring every
/// variable whose name starts with one of `prefixes` to be present with its shape. Returns the
/// names of `named` that matched no variable.
pub fn load_into(
    vs: &tch::nn::VarStore,
    named: &[(String, Tensor)],
    file: &str,
    prefixes: &[&str],
) -> Result<Vec<String>> {
    let vars = vs.variables();
    let by_name: HashMap<&str, &Tensor> = named.iter().map(|(n, t)| (n.as_str(), t)).collect();
    let mut wanted: Vec<&String> = vars
        .keys()
        .filter(|k| prefixes.iter().any(|p| k.starts_with(p)))
        .collect();
    wanted.sort();
    for name in wanted {
        let var = &vars[name];
        let src = by_name
            .get(name.as_str())
            .ok_or_else(|| PolicyError::Weights {
                file: file.to_string(),
                reason: format!("tensor {name} is missing"),
            })?;
        // Casting is for a float file read at another precision; an integer or boolean tensor
        // where the model has a float is another file's tensor, not a rounding of this one.
        if is_float(var.kind()) && !is_float(src.kind()) {
            return Err(PolicyError::Weights {
                file: file.to_string(),
                reason: format!(
                    "tensor {name} is {:?}, the model needs a floating-point tensor (F32 or BF16)",
                    src.kind()
                ),
            });
        }
        if src.size() != var.size() {
            return Err(PolicyError::Weights {
                file: file.to_string(),
                reason: format!(
                    "tensor {name} has shape {:?}, the model needs {:?}",
                    src.size(),
                    var.size()
                ),
            });
        }
        let mut dst = var.shallow_clone();
        tch::no_grad(|| dst.copy_(&src.to_kind(var.kind())));
    }
    Ok(named
        .iter()
        .filter(|(n, _)| !vars.contains_key(n))
        .map(|(n, _)| n.clone())
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serialized_bytes_do_not_depend_on_hash_order() {
        let named = vec![
            ("b.w".to_string(), Tensor::from_slice(&[1.0f32, 2.0])),
            ("a.w".to_string(), Tensor::from_slice(&[3i64])),
        ];
        let meta: BTreeMap<String, String> = (0..20)
            .map(|i| (format!("key{i}"), format!("v{i}")))
            .collect();
        let first = serialize(&named, &meta).unwrap();
        for _ in 0..10 {
            assert_eq!(serialize(&named, &meta).unwrap(), first);
        }
        let (back, m) = deserialize(&first, "mem").unwrap();
        assert_eq!(m, meta);
        assert_eq!(back[0].0, "a.w");
        assert_eq!(Vec::<f32>::try_from(&back[1].1).unwrap(), vec![1.0, 2.0]);
        assert_eq!(u64::from_le_bytes(first[..8].try_into().unwrap()) % 8, 0);
    }
}
