//! A memory-mapped safetensors reader (and the header writer `export` needs).
//!
//! The format: 8 bytes little-endian header length N, N bytes of JSON (`name -> {dtype, shape,
//! data_offsets}` plus an optional `__metadata__` string map), then the data section. Offsets are
//! relative to the data section. We parse it ourselves rather than through the `safetensors` crate
//! because that crate rejects files in which two names point at the same bytes, and PyTorch
//! checkpoints with tied weights can be converted that way; here such names are recognised as one
//! storage (see [`SafeTensorsFile::shares_storage_with`]). Partial overlaps stay an error.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use memmap2::Mmap;
use serde::{Deserialize, Serialize};

use crate::error::{CkptError, Result};

/// Largest header accepted (the reference implementation uses the same bound).
const MAX_HEADER: u64 = 100_000_000;

/// Element types of the safetensors format that this crate can compare.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Dtype {
    #[serde(rename = "BOOL")]
    Bool,
    U8,
    I8,
    #[serde(rename = "F8_E4M3")]
    F8E4M3,
    #[serde(rename = "F8_E5M2")]
    F8E5M2,
    U16,
    I16,
    F16,
    BF16,
    U32,
    I32,
    F32,
    U64,
    I64,
    F64,
}

impl Dtype {
    pub fn parse(s: &str) -> Option<Dtype> {
        Some(match s {
            "BOOL" => Dtype::Bool,
            "U8" => Dtype::U8,
            "I8" => Dtype::I8,
            "F8_E4M3" => Dtype::F8E4M3,
            "F8_E5M2" => Dtype::F8E5M2,
            "U16" => Dtype::U16,
            "I16" => Dtype::I16,
            "F16" => Dtype::F16,
            "BF16" => Dtype::BF16,
            "U32" => Dtype::U32,
            "I32" => Dtype::I32,
            "F32" => Dtype::F32,
            "U64" => Dtype::U64,
            "I64" => Dtype::I64,
            "F64" => Dtype::F64,
            _ => return None,
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            Dtype::Bool => "BOOL",
            Dtype::U8 => "U8",
            Dtype::I8 => "I8",
            Dtype::F8E4M3 => "F8_E4M3",
            Dtype::F8E5M2 => "F8_E5M2",
            Dtype::U16 => "U16",
            Dtype::I16 => "I16",
            Dtype::F16 => "F16",
            Dtype::BF16 => "BF16",
            Dtype::U32 => "U32",
            Dtype::I32 => "I32",
            Dtype::F32 => "F32",
            Dtype::U64 => "U64",
            Dtype::I64 => "I64",
            Dtype::F64 => "F64",
        }
    }

    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            Dtype::Bool | Dtype::U8 | Dtype::I8 | Dtype::F8E4M3 | Dtype::F8E5M2 => 1,
            Dtype::U16 | Dtype::I16 | Dtype::F16 | Dtype::BF16 => 2,
            Dtype::U32 | Dtype::I32 | Dtype::F32 => 4,
            Dtype::U64 | Dtype::I64 | Dtype::F64 => 8,
        }
    }
}

impl std::fmt::Display for Dtype {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One tensor entry of the header. `begin..end` is relative to the data section.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorInfo {
    pub name: String,
    pub dtype: Dtype,
    pub shape: Vec<u64>,
    pub begin: usize,
    pub end: usize,
}

impl TensorInfo {
    pub fn numel(&self) -> u64 {
        self.shape.iter().product()
    }
}

enum Backing {
    Map(Mmap),
    Owned(Vec<u8>),
}

/// An opened safetensors file: the parsed header over a memory map of the file.
pub struct SafeTensorsFile {
    path: PathBuf,
    backing: Backing,
    data_start: usize,
    /// Sorted by name.
    tensors: Vec<TensorInfo>,
    /// For each tensor (same order), the index of the first-named tensor with the same bytes.
    storage_of: Vec<Option<usize>>,
    metadata: BTreeMap<String, String>,
}

impl SafeTensorsFile {
    /// Memory-maps and parses `path`.
    pub fn open(path: &Path) -> Result<SafeTensorsFile> {
        let file = File::open(path).map_err(CkptError::io("open", path))?;
        // SAFETY: the map is read-only; checkpoint files are replaced by rename, never rewritten in
        // place, so the mapped inode does not change under us.
        let map = unsafe { Mmap::map(&file) }.map_err(CkptError::io("mmap", path))?;
        #[cfg(unix)]
        {
            // Advice only; a refusal changes speed, not results.
            let _ = map.advise(memmap2::Advice::Sequential);
        }
        Self::parse(path.to_path_buf(), Backing::Map(map))
    }

    /// Parses an in-memory file; `label` names it in errors.
    pub fn from_bytes(label: &Path, bytes: Vec<u8>) -> Result<SafeTensorsFile> {
        Self::parse(label.to_path_buf(), Backing::Owned(bytes))
    }

    fn parse(path: PathBuf, backing: Backing) -> Result<SafeTensorsFile> {
        let bytes: &[u8] = match &backing {
            Backing::Map(m) => m,
            Backing::Owned(v) => v,
        };
        let bad = |reason: String| CkptError::Safetensors {
            path: path.clone(),
            reason,
        };
        if bytes.len() < 8 {
            return Err(bad(format!(
                "{} bytes: too short for the 8-byte header length",
                bytes.len()
            )));
        }
        let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes"));
        if n > MAX_HEADER {
            return Err(bad(format!("header length {n} exceeds {MAX_HEADER}")));
        }
        if n > bytes.len() as u64 - 8 {
            return Err(bad(format!(
                "header length {n} runs past the end of the {}-byte file",
                bytes.len()
            )));
        }
        let data_start = 8 + n as usize;
        let data_len = bytes.len() - data_start;
        let header: serde_json::Value = serde_json::from_slice(&bytes[8..data_start])
            .map_err(|e| bad(format!("header is not JSON: {e}")))?;
        let obj = header
            .as_object()
            .ok_or_else(|| bad("header is not a JSON object".into()))?;

        let mut metadata = BTreeMap::new();
        let mut tensors = Vec::with_capacity(obj.len());
        for (name, entry) in obj {
            if name == "__metadata__" {
                let m = entry
                    .as_object()
                    .ok_or_else(|| bad("__metadata__ is not an object".into()))?;
                for (k, v) in m {
                    let v = v.as_str().ok_or_else(|| {
                        bad(format!("__metadata__ value of {k:?} is not a string"))
                    })?;
                    metadata.insert(k.clone(), v.to_string());
                }
                continue;
            }
            tensors.push(parse_entry(&path, name, entry, data_len)?);
        }
        tensors.sort_by(|a, b| a.name.cmp(&b.name));
        let storage_of = find_shared_storage(&path, &tensors)?;
        Ok(SafeTensorsFile {
            path,
            backing,
            data_start,
            tensors,
            storage_of,
            metadata,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn bytes(&self) -> &[u8] {
        match &self.backing {
            Backing::Map(m) => m,
            Backing::Owned(v) => v,
        }
    }

    /// The whole file.
    pub fn file_bytes(&self) -> &[u8] {
        self.bytes()
    }

    /// The bytes after the header.
    pub fn data_section(&self) -> &[u8] {
        &self.bytes()[self.data_start..]
    }

    /// Header length plus the 8 length bytes.
    pub fn data_start(&self) -> usize {
        self.data_start
    }

    /// All tensors, sorted by name.
    pub fn tensors(&self) -> &[TensorInfo] {
        &self.tensors
    }

    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.metadata
    }

    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.tensors
            .binary_search_by(|t| t.name.as_str().cmp(name))
            .ok()
    }

    pub fn get(&self, name: &str) -> Option<&TensorInfo> {
        self.index_of(name).map(|i| &self.tensors[i])
    }

    /// The raw little-endian bytes of a tensor.
    pub fn data(&self, t: &TensorInfo) -> &[u8] {
        &self.data_section()[t.begin..t.end]
    }

    /// If `name` occupies exactly the same bytes as an earlier-named tensor (tied weights saved
    /// under two names), that tensor's name.
    pub fn shares_storage_with(&self, name: &str) -> Option<&str> {
        let i = self.index_of(name)?;
        self.storage_of[i].map(|j| self.tensors[j].name.as_str())
    }
}

fn parse_entry(
    path: &Path,
    name: &str,
    entry: &serde_json::Value,
    data_len: usize,
) -> Result<TensorInfo> {
    let bad = |reason: String| CkptError::SafetensorsTensor {
        path: path.to_path_buf(),
        tensor: name.to_string(),
        reason,
    };
    let dtype_s = entry
        .get("dtype")
        .and_then(|d| d.as_str())
        .ok_or_else(|| bad("missing string field \"dtype\"".into()))?;
    let dtype =
        Dtype::parse(dtype_s).ok_or_else(|| bad(format!("unsupported dtype {dtype_s:?}")))?;
    let shape = entry
        .get("shape")
        .and_then(|s| s.as_array())
        .ok_or_else(|| bad("missing array field \"shape\"".into()))?
        .iter()
        .map(|d| d.as_u64())
        .collect::<Option<Vec<u64>>>()
        .ok_or_else(|| bad("\"shape\" holds a value that is not a non-negative integer".into()))?;
    let offs = entry
        .get("data_offsets")
        .and_then(|s| s.as_array())
        .filter(|a| a.len() == 2)
        .and_then(|a| Some((a[0].as_u64()?, a[1].as_u64()?)))
        .ok_or_else(|| bad("\"data_offsets\" is not a pair of non-negative integers".into()))?;
    let (begin, end) = offs;
    if end < begin {
        return Err(bad(format!(
            "data_offsets [{begin}, {end}] end before they begin"
        )));
    }
    if end > data_len as u64 {
        return Err(bad(format!(
            "data_offsets [{begin}, {end}] run past the {data_len}-byte data section (truncated file?)"
        )));
    }
    let numel = shape
        .iter()
        .try_fold(1u64, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| bad(format!("shape {shape:?} overflows")))?;
    let want = numel
        .checked_mul(dtype.size() as u64)
        .ok_or_else(|| bad(format!("shape {shape:?} overflows")))?;
    if end - begin != want {
        return Err(bad(format!(
            "data_offsets [{begin}, {end}] hold {} bytes but {dtype} {shape:?} needs {want}",
            end - begin
        )));
    }
    Ok(TensorInfo {
        name: name.to_string(),
        dtype,
        shape,
        begin: begin as usize,
        end: end as usize,
    })
}

/// Tensors over identical byte ranges are one storage; partially overlapping ranges are an error.
/// Zero-length tensors hold no bytes and never alias.
fn find_shared_storage(path: &Path, tensors: &[TensorInfo]) -> Result<Vec<Option<usize>>> {
    let mut order: Vec<usize> = (0..tensors.len())
        .filter(|&i| tensors[i].end > tensors[i].begin)
        .collect();
    // By range, then by name (tensors are name-sorted, so index order is name order).
    order.sort_by_key(|&i| (tensors[i].begin, tensors[i].end, i));
    let mut storage_of = vec![None; tensors.len()];
    let mut prev: Option<usize> = None; // canonical tensor of the current range
    let mut max_end = 0usize;
    let mut max_end_owner = 0usize;
    for &i in &order {
        let t = &tensors[i];
        if let Some(p) = prev {
            let pt = &tensors[p];
            if (t.begin, t.end) == (pt.begin, pt.end) {
                storage_of[i] = Some(p);
                continue;
            }
        }
        if t.begin < max_end {
            return Err(CkptError::SafetensorsTensor {
                path: path.to_path_buf(),
                tensor: t.name.clone(),
                reason: format!(
                    "bytes [{}, {}) partly overlap tensor {:?}",
                    t.begin, t.end, tensors[max_end_owner].name
                ),
            });
        }
        prev = Some(i);
        if t.end > max_end {
            max_end = t.end;
            max_end_owner = i;
        }
    }
    Ok(storage_of)
}

/// Builds a safetensors header block (length prefix + JSON padded with spaces to a multiple of 8,
/// so the data section stays 8-byte aligned) for tensors whose offsets are already laid out.
pub fn encode_header(tensors: &[TensorInfo], metadata: &BTreeMap<String, String>) -> Vec<u8> {
    let mut obj = serde_json::Map::new();
    if !metadata.is_empty() {
        obj.insert(
            "__metadata__".into(),
            serde_json::to_value(metadata).expect("string map"),
        );
    }
    for t in tensors {
        obj.insert(
            t.name.clone(),
            serde_json::json!({
                "dtype": t.dtype.name(),
                "shape": t.shape,
                "data_offsets": [t.begin, t.end],
            }),
        );
    }
    let mut json = serde_json::to_vec(&obj).expect("JSON of strings and integers");
    let pad = (8 - json.len() % 8) % 8;
    json.resize(json.len() + pad, b' ');
    let mut out = Vec::with_capacity(8 + json.len());
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(&json);
    out
}

/// Serializes named tensors (given as raw little-endian bytes) into a safetensors file, in the
/// order given. Used for synthetic files in tests and benchmarks; the trainer writes through tch.
pub fn serialize(
    tensors: &[(&str, Dtype, &[u64], &[u8])],
    metadata: &BTreeMap<String, String>,
) -> Vec<u8> {
    let mut infos = Vec::with_capacity(tensors.len());
    let mut off = 0usize;
    for (name, dtype, shape, data) in tensors {
        infos.push(TensorInfo {
            name: name.to_string(),
            dtype: *dtype,
            shape: shape.to_vec(),
            begin: off,
            end: off + data.len(),
        });
        off += data.len();
    }
    let mut out = encode_header(&infos, metadata);
    out.reserve(off);
    for (_, _, _, data) in tensors {
        out.extend_from_slice(data);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f32_bytes(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    #[test]
    fn round_trips_through_serialize() {
        let a = f32_bytes(&[1.0, 2.0, 3.0, 4.0]);
        let b: Vec<u8> = vec![7, 0, 9, 0];
        let mut meta = BTreeMap::new();
        meta.insert("k".to_string(), "v".to_string());
        let file = serialize(
            &[("w", Dtype::F32, &[2, 2], &a), ("b", Dtype::BF16, &[2], &b)],
            &meta,
        );
        let st = SafeTensorsFile::from_bytes(Path::new("mem"), file).unwrap();
        assert_eq!(st.data_start() % 8, 0);
        let names: Vec<_> = st.tensors().iter().map(|t| t.name.as_str()).collect();
        assert_eq!(names, ["b", "w"]);
        assert_eq!(st.data(st.get("w").unwrap()), &a[..]);
        assert_eq!(st.data(st.get("b").unwrap()), &b[..]);
        assert_eq!(st.get("w").unwrap().shape, vec![2, 2]);
        assert_eq!(st.metadata()["k"], "v");
    }

    fn raw_file(header: &str, data: &[u8]) -> Vec<u8> {
        let mut out = (header.len() as u64).to_le_bytes().to_vec();
        out.extend_from_slice(header.as_bytes());
        out.extend_from_slice(data);
        out
    }

    #[test]
    fn identical_ranges_share_storage_and_empty_tensors_do_not() {
        let h = r#"{"b.w":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},
                    "a.w":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},
                    "e1":{"dtype":"F32","shape":[0],"data_offsets":[8,8]},
                    "e2":{"dtype":"F32","shape":[0,3],"data_offsets":[8,8]},
                    "c":{"dtype":"U8","shape":[1],"data_offsets":[8,9]}}"#;
        let st = SafeTensorsFile::from_bytes(Path::new("tied"), raw_file(h, &[0; 9])).unwrap();
        assert_eq!(st.shares_storage_with("b.w"), Some("a.w"));
        assert_eq!(st.shares_storage_with("a.w"), None);
        assert_eq!(st.shares_storage_with("e2"), None);
        assert_eq!(st.shares_storage_with("c"), None);
    }

    #[test]
    fn partial_overlap_is_refused_naming_both_tensors() {
        let h = r#"{"x":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},
                    "y":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}}"#;
        let err = SafeTensorsFile::from_bytes(Path::new("f.st"), raw_file(h, &[0; 8]))
            .err()
            .unwrap();
        let msg = err.to_string();
        assert!(
            msg.contains("f.st") && msg.contains("\"y\"") && msg.contains("\"x\""),
            "{msg}"
        );
    }

    #[test]
    fn malformed_headers_name_file_and_tensor() {
        let cases = [
            (
                r#"{"w":{"dtype":"F32","shape":[3],"data_offsets":[0,8]}}"#,
                "needs 12",
            ),
            (
                r#"{"w":{"dtype":"F32","shape":[4],"data_offsets":[0,16]}}"#,
                "run past",
            ),
            (
                r#"{"w":{"dtype":"Q4","shape":[2],"data_offsets":[0,8]}}"#,
                "unsupported dtype",
            ),
            (
                r#"{"w":{"dtype":"F32","shape":[-2],"data_offsets":[0,8]}}"#,
                "shape",
            ),
            (r#"{"w":{"dtype":"F32","shape":[2]}}"#, "data_offsets"),
        ];
        for (h, want) in cases {
            let err = SafeTensorsFile::from_bytes(Path::new("bad.st"), raw_file(h, &[0; 8]))
                .err()
                .unwrap();
            let msg = err.to_string();
            assert!(
                msg.contains("bad.st") && msg.contains("\"w\"") && msg.contains(want),
                "{msg}"
            );
        }
        let err = SafeTensorsFile::from_bytes(Path::new("short.st"), vec![1, 2, 3])
            .err()
            .unwrap();
        assert!(err.to_string().contains("short.st"));
        let mut huge = 1000u64.to_le_bytes().to_vec();
        huge.extend_from_slice(b"{}");
        let err = SafeTensorsFile::from_bytes(Path::new("cut.st"), huge)
            .err()
            .unwrap();
        assert!(err.to_string().contains("runs past the end"), "{err}");
    }
}
