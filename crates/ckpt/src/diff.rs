//! Element-by-element comparison of two safetensors files, per group of tensors
//! (docs/checkpoints.md, "Diff"): element counts, bit-identical elements (the absorption
//! measure), tensors moved, and relative Frobenius movement ‖B − A‖/‖A‖ in f64.
//!
//! Both files are memory-mapped; tensors are cut into fixed chunks compared in parallel, and the
//! chunk sums are folded in a fixed order, so a report does not depend on the thread count.

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::groups::{Alias, Groups, OTHER, TOTAL};
use crate::kernel::{compare, Acc};
use crate::st::{Dtype, SafeTensorsFile, TensorInfo};

/// Bytes per parallel work item (a multiple of every element size).
const CHUNK_BYTES: usize = 1 << 20;

#[derive(Debug, Clone)]
pub struct DiffOptions {
    pub groups: Groups,
    pub aliases: Vec<Alias>,
}

impl Default for DiffOptions {
    fn default() -> Self {
        DiffOptions {
            groups: Groups::flowgate_default(),
            aliases: Vec::new(),
        }
    }
}

/// One row of the report: a group of tensors, or the total.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroupStats {
    pub name: String,
    /// The name prefix that selects the group (`None` for `other` and `total`).
    pub prefix: Option<String>,
    /// Tensors compared (present in both files with the same dtype and shape, counted once).
    pub tensors: u64,
    /// Tensors with at least one element whose bits changed.
    pub tensors_moved: u64,
    pub elements: u64,
    pub identical_elements: u64,
    /// ‖B − A‖ over the group.
    #[serde(with = "nonfinite")]
    pub moved_norm: f64,
    /// ‖A‖ over the group.
    #[serde(with = "nonfinite")]
    pub base_norm: f64,
    /// 100 × identical_elements / elements; `None` for an empty group.
    pub identical_element_pct: Option<f64>,
    /// 100 × (tensors − tensors_moved) / tensors; `None` for an empty group.
    pub identical_tensor_pct: Option<f64>,
    /// ‖B − A‖ / ‖A‖. Exactly 0 when nothing moved; `None` when undefined (empty group, ‖A‖ = 0
    /// with movement, or non-finite values in the weights).
    pub rel_frobenius: Option<f64>,
}

impl GroupStats {
    fn from_parts(
        name: &str,
        prefix: Option<String>,
        acc: &Acc,
        tensors: u64,
        moved: u64,
    ) -> GroupStats {
        let pct = |num: u64, den: u64| (den > 0).then(|| 100.0 * num as f64 / den as f64);
        let rel = if tensors == 0 {
            None
        } else if acc.moved_sq == 0.0 {
            Some(0.0)
        } else {
            // ‖B − A‖_F / ‖A‖_F (paper appendix "Per-task and per-seed results", the
            // movement panel; appendix "Parameter movement, read from the weights").
            let r = (acc.moved_sq / acc.base_sq).sqrt();
            r.is_finite().then_some(r)
        };
        GroupStats {
            name: name.to_string(),
            prefix,
            tensors,
            tensors_moved: moved,
            elements: acc.elements,
            identical_elements: acc.identical,
            moved_norm: acc.moved_sq.sqrt(),
            base_norm: acc.base_sq.sqrt(),
            identical_element_pct: pct(acc.identical, acc.elements),
            identical_tensor_pct: pct(tensors - moved, tensors),
            rel_frobenius: rel,
        }
    }

    /// The absorption measure: the fraction (0..=1) of elements whose bits did not change (paper
    /// appendix "Precision: configuration evidence and the fp32 pilot", the element-level table:
    /// 96.02% of the action-expert body over three iterations).
    pub fn absorbed(&self) -> Option<f64> {
        (self.elements > 0).then(|| self.identical_elements as f64 / self.elements as f64)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TensorDiff {
    pub name: String,
    pub group: String,
    pub dtype: Dtype,
    pub shape: Vec<u64>,
    pub elements: u64,
    pub identical_elements: u64,
    #[serde(with = "nonfinite")]
    pub moved_norm: f64,
    #[serde(with = "nonfinite")]
    pub base_norm: f64,
}

impl TensorDiff {
    pub fn moved(&self) -> bool {
        self.identical_elements < self.elements
    }
}

/// A tensor present in one file only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OneSided {
    pub name: String,
    pub group: String,
    pub dtype: Dtype,
    pub shape: Vec<u64>,
}

/// A tensor present in both files whose dtype or shape differs: not compared.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Mismatch {
    pub name: String,
    pub group: String,
    pub a_dtype: Dtype,
    pub a_shape: Vec<u64>,
    pub b_dtype: Dtype,
    pub b_shape: Vec<u64>,
}

/// A second name for a tensor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Duplicate {
    pub name: String,
    pub same_as: String,
    /// How the pair was found and checked in each file.
    pub evidence: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DiffReport {
    pub a: PathBuf,
    pub b: PathBuf,
    /// The configured groups in order, then `other`.
    pub groups: Vec<GroupStats>,
    pub total: GroupStats,
    /// Every compared tensor, by name (duplicates counted once are not here).
    pub tensors: Vec<TensorDiff>,
    pub only_in_a: Vec<OneSided>,
    pub only_in_b: Vec<OneSided>,
    pub mismatched: Vec<Mismatch>,
    /// Second names holding the same data in both files: counted once, under `same_as`.
    pub duplicates: Vec<Duplicate>,
    /// Names that share storage (or are declared aliases) in one file but hold different data in
    /// the other: counted as separate tensors.
    pub divergent_duplicates: Vec<Duplicate>,
}

impl DiffReport {
    /// A group row by name (`other` and `total` included).
    pub fn group(&self, name: &str) -> Option<&GroupStats> {
        if name == TOTAL {
            return Some(&self.total);
        }
        self.groups.iter().find(|g| g.name == name)
    }

    /// Bit-identical element fraction of a group (see [`GroupStats::absorbed`]).
    pub fn absorbed(&self, group: &str) -> Option<f64> {
        self.group(group).and_then(GroupStats::absorbed)
    }
}

/// Opens two safetensors files and diffs them.
pub fn diff_files(a: &Path, b: &Path, opts: &DiffOptions) -> Result<DiffReport> {
    let fa = SafeTensorsFile::open(a)?;
    let fb = SafeTensorsFile::open(b)?;
    Ok(diff(&fa, &fb, opts))
}

fn same_data(f: &SafeTensorsFile, x: &TensorInfo, y: &TensorInfo) -> bool {
    x.dtype == y.dtype && x.shape == y.shape && f.data(x) == f.data(y)
}

/// Diffs two opened files: split the names, set second names aside, compare in parallel, fold
/// into groups.
pub fn diff(a: &SafeTensorsFile, b: &SafeTensorsFile, opts: &DiffOptions) -> DiffReport {
    let groups = &opts.groups;
    let Split {
        only_in_a,
        only_in_b,
        mismatched,
        mut comparable,
    } = split(a, b, groups);
    let (duplicates, divergent_duplicates) = second_names(a, b, &opts.aliases, &mut comparable);
    let per_tensor = compare_tensors(a, b, &comparable);
    let (rows, total, tensors) = fold_groups(groups, &comparable, &per_tensor);
    DiffReport {
        a: a.path().to_path_buf(),
        b: b.path().to_path_buf(),
        groups: rows,
        total,
        tensors,
        only_in_a,
        only_in_b,
        mismatched,
        duplicates,
        divergent_duplicates,
    }
}

/// The names of two files: in one only, in both with different dtype or shape, comparable.
struct Split<'a> {
    only_in_a: Vec<OneSided>,
    only_in_b: Vec<OneSided>,
    mismatched: Vec<Mismatch>,
    comparable: Vec<(&'a TensorInfo, &'a TensorInfo)>,
}

fn split<'a>(a: &'a SafeTensorsFile, b: &'a SafeTensorsFile, groups: &Groups) -> Split<'a> {
    let group_of = |name: &str| groups.name(groups.assign(name)).to_string();
    let one_sided = |t: &TensorInfo| OneSided {
        name: t.name.clone(),
        group: group_of(&t.name),
        dtype: t.dtype,
        shape: t.shape.clone(),
    };
    let mut s = Split {
        only_in_a: Vec::new(),
        only_in_b: Vec::new(),
        mismatched: Vec::new(),
        comparable: Vec::new(),
    };
    for ta in a.tensors() {
        match b.get(&ta.name) {
            None => s.only_in_a.push(one_sided(ta)),
            Some(tb) if tb.dtype != ta.dtype || tb.shape != ta.shape => {
                s.mismatched.push(Mismatch {
                    name: ta.name.clone(),
                    group: group_of(&ta.name),
                    a_dtype: ta.dtype,
                    a_shape: ta.shape.clone(),
                    b_dtype: tb.dtype,
                    b_shape: tb.shape.clone(),
                })
            }
            Some(tb) => s.comparable.push((ta, tb)),
        }
    }
    for tb in b.tensors() {
        if a.get(&tb.name).is_none() {
            s.only_in_b.push(one_sided(tb));
        }
    }
    s
}

/// Second names (shared storage in either file, or a declared alias): a pair holding the same
/// data in both files is counted once and leaves `comparable`; a pair that diverges in one file
/// stays, as two tensors. Returns (duplicates, divergent duplicates).
fn second_names<'a>(
    a: &SafeTensorsFile,
    b: &SafeTensorsFile,
    aliases: &[Alias],
    comparable: &mut Vec<(&'a TensorInfo, &'a TensorInfo)>,
) -> (Vec<Duplicate>, Vec<Duplicate>) {
    let comparable_names: std::collections::BTreeSet<&'a str> =
        comparable.iter().map(|&(t, _)| t.name.as_str()).collect();
    let mut duplicates = Vec::new();
    let mut divergent_duplicates = Vec::new();
    comparable.retain(|(ta, tb)| {
        let name = ta.name.as_str();
        let shared_a = a.shares_storage_with(name).map(str::to_string);
        let shared_b = b.shares_storage_with(name).map(str::to_string);
        let declared = aliases.iter().find_map(|al| al.canonical_of(name));
        let Some(canon) = shared_a.clone().or(shared_b.clone()).or(declared) else {
            return true;
        };
        if !comparable_names.contains(canon.as_str()) {
            return true;
        }
        let (ca, cb) = (a.get(&canon).unwrap(), b.get(&canon).unwrap());
        let how = |shared: &Option<String>, f: &SafeTensorsFile, t: &TensorInfo, c: &TensorInfo| {
            if shared.as_deref() == Some(canon.as_str()) {
                Some("same storage")
            } else if same_data(f, t, c) {
                Some("equal data")
            } else {
                None
            }
        };
        let ha = how(&shared_a, a, ta, ca);
        let hb = how(&shared_b, b, tb, cb);
        let evidence = format!(
            "A: {}; B: {}",
            ha.unwrap_or("different data"),
            hb.unwrap_or("different data")
        );
        let d = Duplicate {
            name: name.to_string(),
            same_as: canon.clone(),
            evidence,
        };
        if ha.is_some() && hb.is_some() {
            duplicates.push(d);
            false
        } else {
            divergent_duplicates.push(d);
            true
        }
    });
    (duplicates, divergent_duplicates)
}

/// One accumulator per comparable tensor: the tensors are cut into `CHUNK_BYTES` work items
/// compared in parallel, and the chunk sums are added back in tensor order (thread-count free).
fn compare_tensors(
    a: &SafeTensorsFile,
    b: &SafeTensorsFile,
    comparable: &[(&TensorInfo, &TensorInfo)],
) -> Vec<Acc> {
    // Work items: (tensor index, byte offset, byte length) in tensor order.
    let mut work: Vec<(usize, usize, usize)> = Vec::new();
    for (i, (ta, _)) in comparable.iter().enumerate() {
        let len = ta.end - ta.begin;
        let mut off = 0;
        while off < len {
            let n = CHUNK_BYTES.min(len - off);
            work.push((i, off, n));
            off += n;
        }
    }
    let sums: Vec<Acc> = work
        .par_iter()
        .map(|&(i, off, n)| {
            let (ta, tb) = comparable[i];
            compare(
                ta.dtype,
                &a.data(ta)[off..off + n],
                &b.data(tb)[off..off + n],
            )
        })
        .collect();
    let mut per_tensor = vec![Acc::default(); comparable.len()];
    for (&(i, _, _), s) in work.iter().zip(&sums) {
        per_tensor[i].add(s);
    }
    per_tensor
}

/// Folds the tensors into their groups in name order, then the groups into the total. Returns
/// (group rows ending with `other`, total row, tensor rows).
fn fold_groups(
    groups: &Groups,
    comparable: &[(&TensorInfo, &TensorInfo)],
    per_tensor: &[Acc],
) -> (Vec<GroupStats>, GroupStats, Vec<TensorDiff>) {
    let ngroups = groups.groups().len() + 1;
    let mut gacc = vec![Acc::default(); ngroups];
    let mut gcount = vec![(0u64, 0u64); ngroups];
    let mut tensors = Vec::with_capacity(comparable.len());
    for ((ta, _), acc) in comparable.iter().zip(per_tensor) {
        let g = groups.assign(&ta.name);
        gacc[g].add(acc);
        gcount[g].0 += 1;
        gcount[g].1 += (acc.identical < acc.elements) as u64;
        tensors.push(TensorDiff {
            name: ta.name.clone(),
            group: groups.name(g).to_string(),
            dtype: ta.dtype,
            shape: ta.shape.clone(),
            elements: acc.elements,
            identical_elements: acc.identical,
            moved_norm: acc.moved_sq.sqrt(),
            base_norm: acc.base_sq.sqrt(),
        });
    }
    let mut total = Acc::default();
    let mut total_count = (0, 0);
    let mut rows = Vec::with_capacity(ngroups);
    for g in 0..ngroups {
        total.add(&gacc[g]);
        total_count.0 += gcount[g].0;
        total_count.1 += gcount[g].1;
        let prefix = groups.groups().get(g).map(|x| x.prefix.clone());
        rows.push(GroupStats::from_parts(
            groups.name(g),
            prefix,
            &gacc[g],
            gcount[g].0,
            gcount[g].1,
        ));
    }
    debug_assert_eq!(rows.last().map(|r| r.name.as_str()), Some(OTHER));
    let total = GroupStats::from_parts(TOTAL, None, &total, total_count.0, total_count.1);
    (rows, total, tensors)
}

/// JSON has no NaN or ∞: write them as `null` and read `null` back as NaN.
mod nonfinite {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}
