//! The diff numbers on hand-built files: bit-level identity, relative Frobenius, groups,
//! one-sided and mismatched tensors, duplicates; and diff(a, a) as a property.

mod common;

use std::path::Path;

use ckpt::{diff, Alias, DiffOptions, Dtype, Groups, SafeTensorsFile};
use common::*;
use proptest::prelude::*;

fn open(label: &str, tensors: &[T]) -> SafeTensorsFile {
    SafeTensorsFile::from_bytes(Path::new(label), file(tensors)).unwrap()
}

fn opts(groups: &[&str]) -> DiffOptions {
    DiffOptions {
        groups: Groups::parse(&groups.iter().map(|s| s.to_string()).collect::<Vec<_>>()).unwrap(),
        aliases: vec![],
    }
}

#[test]
fn bf16_one_ulp_counts_as_moved() {
    let a = open(
        "a",
        &[t(
            "trunk.w",
            Dtype::BF16,
            &[4],
            bf16s(&[1.0, 2.0, 3.0, 0.5]),
        )],
    );
    // 0x3f81 is the next bf16 above 1.0 = 1 + 2^-7.
    let b = open(
        "b",
        &[t(
            "trunk.w",
            Dtype::BF16,
            &[4],
            u16s(&[0x3f81, 0x4000, 0x4040, 0x3f00]),
        )],
    );
    let r = diff(&a, &b, &DiffOptions::default());
    let g = r.group("trunk").unwrap();
    assert_eq!((g.elements, g.identical_elements), (4, 3));
    assert_eq!((g.tensors, g.tensors_moved), (1, 1));
    assert_eq!(g.identical_element_pct, Some(75.0));
    assert_eq!(g.identical_tensor_pct, Some(0.0));
    assert_eq!(g.moved_norm, 2f64.powi(-7));
    assert_eq!(g.base_norm, 14.25f64.sqrt());
    assert_eq!(g.rel_frobenius, Some((2f64.powi(-14) / 14.25).sqrt()));
    assert_eq!(r.absorbed("trunk"), Some(0.75));
    assert_eq!(r.total.elements, 4);
    assert_eq!(r.total.rel_frobenius, g.rel_frobenius);
}

#[test]
fn nan_payloads_and_signed_zeros_compare_by_bits() {
    // A: quiet NaN 0x7fc0, NaN 0x7fc1, +0, 1.0. B: same NaN bits, other payload, -0, 1.0.
    let a = open(
        "a",
        &[t(
            "head.w",
            Dtype::BF16,
            &[4],
            u16s(&[0x7fc0, 0x7fc1, 0x0000, 0x3f80]),
        )],
    );
    let b = open(
        "b",
        &[t(
            "head.w",
            Dtype::BF16,
            &[4],
            u16s(&[0x7fc0, 0x7fc2, 0x8000, 0x3f80]),
        )],
    );
    let r = diff(&a, &b, &DiffOptions::default());
    let g = r.group("head").unwrap();
    assert_eq!(
        g.identical_elements, 2,
        "equal NaN bits are identical, other payloads are not"
    );
    assert_eq!(g.tensors_moved, 1);
    assert!(g.moved_norm.is_nan());
    assert_eq!(
        g.rel_frobenius, None,
        "undefined, never reported as a number"
    );

    // Only the sign of a zero changed: the element moved in bits, by 0 in value.
    let a = open("a", &[t("head.w", Dtype::F32, &[2], f32s(&[0.0, 2.0]))]);
    let b = open("b", &[t("head.w", Dtype::F32, &[2], f32s(&[-0.0, 2.0]))]);
    let g = diff(&a, &b, &DiffOptions::default())
        .group("head")
        .unwrap()
        .clone();
    assert_eq!((g.identical_elements, g.tensors_moved), (1, 1));
    assert_eq!(g.rel_frobenius, Some(0.0));

    // Identical NaN bits contribute nothing to ||B - A||; ||A|| is NaN so the ratio is
    // undefined unless nothing moved, in which case movement is exactly 0.
    let a = open(
        "a",
        &[t("head.w", Dtype::F32, &[2], f32s(&[f32::NAN, 2.0]))],
    );
    let g = diff(&a, &a, &DiffOptions::default())
        .group("head")
        .unwrap()
        .clone();
    assert_eq!(g.moved_norm, 0.0);
    assert_eq!(g.rel_frobenius, Some(0.0));
}

#[test]
fn relative_frobenius_is_exact_and_pooled_over_the_group() {
    // t1: ||A||^2 = 25, unchanged. t2: A = 0, B = [0, 5]: ||B-A||^2 = 25.
    // The group ratio pools squares: sqrt(25 / 25) = 1 (t2 alone is undefined).
    let a = open(
        "a",
        &[
            t("value.t1", Dtype::F32, &[2], f32s(&[3.0, 4.0])),
            t("value.t2", Dtype::F64, &[2], f64s(&[0.0, 0.0])),
        ],
    );
    let b = open(
        "b",
        &[
            t("value.t1", Dtype::F32, &[2], f32s(&[3.0, 4.0])),
            t("value.t2", Dtype::F64, &[2], f64s(&[0.0, 5.0])),
        ],
    );
    let r = diff(&a, &b, &DiffOptions::default());
    let g = r.group("value").unwrap();
    assert_eq!(g.rel_frobenius, Some(1.0));
    assert_eq!((g.tensors, g.tensors_moved), (2, 1));
    assert_eq!(g.identical_tensor_pct, Some(50.0));
    assert_eq!(g.identical_elements, 3);

    // f16: 1.0 -> 1 + 2^-10 (one ulp): rel = 2^-10 exactly.
    let a = open("a", &[t("noise.w", Dtype::F16, &[1], u16s(&[0x3c00]))]);
    let b = open("b", &[t("noise.w", Dtype::F16, &[1], u16s(&[0x3c01]))]);
    let r = diff(&a, &b, &DiffOptions::default());
    assert_eq!(
        r.group("noise").unwrap().rel_frobenius,
        Some(2f64.powi(-10))
    );

    // A zero base with movement has no relative movement.
    let a = open("a", &[t("noise.w", Dtype::F32, &[1], f32s(&[0.0]))]);
    let b = open("b", &[t("noise.w", Dtype::F32, &[1], f32s(&[1.0]))]);
    let r = diff(&a, &b, &DiffOptions::default());
    assert_eq!(r.group("noise").unwrap().rel_frobenius, None);
    assert_eq!(r.group("noise").unwrap().moved_norm, 1.0);
}

#[test]
fn groups_first_match_wins_rest_in_other_and_empty_groups_are_shown() {
    let ts = |v: f32| {
        vec![
            t("instr.emb", Dtype::F32, &[1], f32s(&[1.0])),
            t("trunk.l0", Dtype::F32, &[1], f32s(&[v])),
            t("trunk.l1", Dtype::F32, &[1], f32s(&[1.0])),
            t("mystery.w", Dtype::F32, &[1], f32s(&[v])),
        ]
    };
    let r = diff(
        &open("a", &ts(1.0)),
        &open("b", &ts(2.0)),
        &DiffOptions::default(),
    );
    let names: Vec<_> = r.groups.iter().map(|g| g.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "frozen",
            "norm",
            "obs_encoder",
            "trunk",
            "head",
            "value",
            "noise",
            "controller",
            "other"
        ]
    );
    let frozen = r.group("frozen").unwrap();
    assert_eq!((frozen.tensors, frozen.tensors_moved), (1, 0));
    assert_eq!(frozen.identical_element_pct, Some(100.0));
    assert_eq!(frozen.rel_frobenius, Some(0.0));
    let trunk = r.group("trunk").unwrap();
    assert_eq!((trunk.tensors, trunk.tensors_moved), (2, 1));
    assert_eq!(trunk.rel_frobenius, Some(0.5f64.sqrt()));
    let other = r.group("other").unwrap();
    assert_eq!(
        (other.tensors, other.tensors_moved, other.prefix.clone()),
        (1, 1, None)
    );
    let head = r.group("head").unwrap();
    assert_eq!(
        (head.tensors, head.identical_element_pct, head.rel_frobenius),
        (0, None, None)
    );
    assert_eq!(
        (r.total.tensors, r.total.tensors_moved, r.total.elements),
        (4, 2, 4)
    );
    assert_eq!(r.total.rel_frobenius, Some(0.5f64.sqrt()));
    assert_eq!(
        r.tensors
            .iter()
            .find(|t| t.name == "mystery.w")
            .unwrap()
            .group,
        "other"
    );

    // Custom groups replace the defaults.
    let r = diff(
        &open("a", &ts(1.0)),
        &open("b", &ts(2.0)),
        &opts(&["l0=trunk.l0", "all="]),
    );
    let names: Vec<_> = r
        .groups
        .iter()
        .map(|g| (g.name.as_str(), g.tensors))
        .collect();
    assert_eq!(names, [("l0", 1), ("all", 3), ("other", 0)]);
}

#[test]
fn one_sided_and_mismatched_tensors_are_listed_not_dropped() {
    let a = open(
        "a",
        &[
            t("trunk.w", Dtype::F32, &[2], f32s(&[1.0, 2.0])),
            t("trunk.gone", Dtype::F32, &[1], f32s(&[1.0])),
            t("head.w", Dtype::F32, &[2], f32s(&[1.0, 2.0])),
            t("value.w", Dtype::F32, &[2], f32s(&[1.0, 2.0])),
        ],
    );
    let b = open(
        "b",
        &[
            t("trunk.w", Dtype::F32, &[2], f32s(&[1.0, 2.0])),
            t("noise.new", Dtype::BF16, &[1], bf16s(&[1.0])),
            t("head.w", Dtype::BF16, &[2], bf16s(&[1.0, 2.0])),
            t("value.w", Dtype::F32, &[1, 2], f32s(&[1.0, 2.0])),
        ],
    );
    let r = diff(&a, &b, &DiffOptions::default());
    assert_eq!(r.only_in_a.len(), 1);
    assert_eq!(
        (r.only_in_a[0].name.as_str(), r.only_in_a[0].group.as_str()),
        ("trunk.gone", "trunk")
    );
    assert_eq!(r.only_in_b.len(), 1);
    assert_eq!(
        (r.only_in_b[0].name.as_str(), r.only_in_b[0].dtype),
        ("noise.new", Dtype::BF16)
    );
    let mm: Vec<_> = r.mismatched.iter().map(|m| m.name.as_str()).collect();
    assert_eq!(mm, ["head.w", "value.w"]);
    assert_eq!(r.mismatched[0].b_dtype, Dtype::BF16);
    assert_eq!(r.mismatched[1].b_shape, vec![1, 2]);
    assert_eq!(r.total.tensors, 1, "only trunk.w is compared");
    let text = ckpt::render::render_diff(&r, false);
    for needle in [
        "only in A: 1",
        "trunk.gone",
        "only in B: 1",
        "noise.new",
        "mismatch (not compared): 2",
    ] {
        assert!(text.contains(needle), "{needle} missing from\n{text}");
    }
}

fn raw(header: &str, data: &[u8]) -> Vec<u8> {
    let mut out = (header.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    out
}

#[test]
fn shared_storage_names_are_counted_once_and_reported() {
    // `flow.w` and `policy.w` point at the same 8 bytes (tied weights).
    let h = r#"{"policy.w":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},
                "flow.w":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}}"#;
    let a = SafeTensorsFile::from_bytes(Path::new("a"), raw(h, &f32s(&[1.0, 2.0]))).unwrap();
    let b = SafeTensorsFile::from_bytes(Path::new("b"), raw(h, &f32s(&[1.0, 3.0]))).unwrap();
    let r = diff(&a, &b, &opts(&["p=policy.", "f=flow."]));
    assert_eq!(r.duplicates.len(), 1);
    assert_eq!(
        (
            r.duplicates[0].name.as_str(),
            r.duplicates[0].same_as.as_str()
        ),
        ("policy.w", "flow.w")
    );
    assert!(r.duplicates[0].evidence.contains("same storage"));
    assert_eq!(
        (
            r.total.tensors,
            r.total.elements,
            r.total.identical_elements
        ),
        (1, 2, 1)
    );
    // Counted under the first-named tensor's group.
    assert_eq!(r.group("f").unwrap().tensors, 1);
    assert_eq!(r.group("p").unwrap().tensors, 0);

    // Tied in A, untied and different in B: both names counted, reported as divergent.
    let hb = r#"{"policy.w":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},
                 "flow.w":{"dtype":"F32","shape":[2],"data_offsets":[8,16]}}"#;
    let b =
        SafeTensorsFile::from_bytes(Path::new("b"), raw(hb, &f32s(&[1.0, 3.0, 1.0, 2.0]))).unwrap();
    let r = diff(&a, &b, &opts(&[]));
    assert!(r.duplicates.is_empty());
    assert_eq!(r.divergent_duplicates.len(), 1);
    assert_eq!(r.total.tensors, 2);
}

#[test]
fn declared_aliases_holding_equal_data_are_counted_once() {
    let ts = |v: f32| {
        vec![
            t("policy.model.w", Dtype::BF16, &[2], bf16s(&[1.0, v])),
            t("flow_model.w", Dtype::BF16, &[2], bf16s(&[1.0, v])),
            t("value.w", Dtype::BF16, &[1], bf16s(&[v])),
        ]
    };
    let o = DiffOptions {
        groups: Groups::flowgate_default(),
        aliases: vec![Alias::parse("flow_model.=policy.model.").unwrap()],
    };
    let r = diff(&open("a", &ts(2.0)), &open("b", &ts(4.0)), &o);
    assert_eq!(r.duplicates.len(), 1);
    assert_eq!(r.duplicates[0].evidence, "A: equal data; B: equal data");
    assert_eq!(
        (
            r.total.tensors,
            r.total.elements,
            r.total.identical_elements
        ),
        (2, 3, 1)
    );
    // Without the declaration both names count.
    let r = diff(
        &open("a", &ts(2.0)),
        &open("b", &ts(4.0)),
        &DiffOptions::default(),
    );
    assert_eq!(r.total.tensors, 3);
}

#[test]
fn files_from_the_reference_safetensors_writer_diff_correctly() {
    use safetensors::tensor::{Dtype as SDtype, TensorView};
    let a_w = bf16s(&[1.0, 2.0, 4.0]);
    let b_w = bf16s(&[1.0, 2.0, 8.0]);
    let bias = f32s(&[0.5; 5]);
    let make = |w: &[u8]| {
        safetensors::serialize(
            [
                (
                    "trunk.w",
                    TensorView::new(SDtype::BF16, vec![3], w).unwrap(),
                ),
                (
                    "instr.b",
                    TensorView::new(SDtype::F32, vec![5], &bias).unwrap(),
                ),
            ],
            None,
        )
        .unwrap()
    };
    let a = SafeTensorsFile::from_bytes(Path::new("a"), make(&a_w)).unwrap();
    let b = SafeTensorsFile::from_bytes(Path::new("b"), make(&b_w)).unwrap();
    let r = diff(&a, &b, &DiffOptions::default());
    let trunk = r.group("trunk").unwrap();
    assert_eq!((trunk.identical_elements, trunk.tensors_moved), (2, 1));
    assert_eq!(trunk.rel_frobenius, Some((16.0f64 / 21.0).sqrt()));
    assert_eq!(
        r.group("frozen").unwrap().identical_element_pct,
        Some(100.0)
    );
}

fn multi_chunk_pair() -> (Vec<T>, Vec<T>) {
    // 3.5 MiB of bf16 in one tensor (several parallel chunks) plus small tensors.
    let n = 3 * (1 << 20) / 2 + 1000;
    let a: Vec<u16> = (0..n).map(|i| 0x3c00 + (i % 977) as u16).collect();
    let mut b = a.clone();
    for i in (0..n).step_by(37) {
        b[i] ^= 1;
    }
    let mk = |v: &[u16]| {
        vec![
            t("trunk.big", Dtype::BF16, &[n as u64], u16s(v)),
            t("trunk.small", Dtype::F32, &[3], f32s(&[1.0, -2.0, 3.0])),
        ]
    };
    (mk(&a), mk(&b))
}

#[test]
fn report_does_not_depend_on_thread_count() {
    let (a, b) = multi_chunk_pair();
    let (fa, fb) = (open("a", &a), open("b", &b));
    let run = |threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| diff(&fa, &fb, &DiffOptions::default()))
    };
    let one = run(1);
    assert_eq!(one, run(2));
    assert_eq!(one, run(5));
    let n = a[0].shape[0];
    let changed = n.div_ceil(37);
    let g = one.group("trunk").unwrap();
    assert_eq!(g.identical_elements, n + 3 - changed);
    // Against a plain sequential f64 loop (summation order differs: relative tolerance).
    let (mut msq, mut bsq) = (0f64, 0f64);
    for (x, y) in a[0].data.chunks(2).zip(b[0].data.chunks(2)) {
        let va = f32::from_bits((u16::from_le_bytes([x[0], x[1]]) as u32) << 16) as f64;
        let vb = f32::from_bits((u16::from_le_bytes([y[0], y[1]]) as u32) << 16) as f64;
        msq += (vb - va) * (vb - va);
        bsq += va * va;
    }
    bsq += 14.0;
    let want = (msq / bsq).sqrt();
    let got = g.rel_frobenius.unwrap();
    assert!((got - want).abs() <= 1e-12 * want, "{got} vs {want}");
}

fn dtype_strategy() -> impl Strategy<Value = Dtype> {
    prop_oneof![
        Just(Dtype::BF16),
        Just(Dtype::F16),
        Just(Dtype::F32),
        Just(Dtype::F64),
        Just(Dtype::I64),
        Just(Dtype::U8)
    ]
}

fn tensors_strategy() -> impl Strategy<Value = Vec<T>> {
    let names = [
        "instr.a",
        "obs.b",
        "trunk.c",
        "head.d",
        "value.e",
        "noise.f",
        "controller.g",
        "zz.h",
    ];
    proptest::collection::vec((0usize..names.len(), dtype_strategy(), 0usize..300), 1..6)
        .prop_flat_map(move |specs| {
            let mut seen = std::collections::BTreeSet::new();
            let specs: Vec<_> = specs.into_iter().filter(|s| seen.insert(s.0)).collect();
            specs
                .into_iter()
                .map(|(ni, dt, n)| {
                    proptest::collection::vec(any::<u8>(), n * dt.size())
                        .prop_map(move |data| t(names[ni], dt, &[n as u64], data))
                })
                .collect::<Vec<_>>()
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Any bytes at all, NaNs included: a file against itself is 100% identical, movement 0.
    #[test]
    fn diff_of_a_file_with_itself_is_identical(tensors in tensors_strategy()) {
        let f = open("a", &tensors);
        let r = diff(&f, &f, &DiffOptions::default());
        for g in r.groups.iter().chain(std::iter::once(&r.total)) {
            prop_assert_eq!(g.tensors_moved, 0);
            prop_assert_eq!(g.identical_elements, g.elements);
            if g.tensors > 0 {
                prop_assert_eq!(g.rel_frobenius, Some(0.0));
                prop_assert_eq!(g.identical_tensor_pct, Some(100.0));
            }
            if g.elements > 0 {
                prop_assert_eq!(g.identical_element_pct, Some(100.0));
            }
        }
        prop_assert_eq!(r.total.tensors as usize, tensors.len());
        prop_assert!(r.only_in_a.is_empty() && r.only_in_b.is_empty() && r.mismatched.is_empty());
    }

    /// Changing k distinct elements of a bf16 tensor leaves exactly n - k bit-identical.
    #[test]
    fn identical_count_is_elements_minus_changed(
        vals in proptest::collection::vec(any::<u16>(), 1..2000),
        picks in proptest::collection::vec(any::<prop::sample::Index>(), 0..50),
    ) {
        let n = vals.len();
        let mut b = vals.clone();
        let idx: std::collections::BTreeSet<usize> = picks.iter().map(|p| p.index(n)).collect();
        for &i in &idx {
            b[i] ^= 0x0100;
        }
        let fa = open("a", &[t("trunk.w", Dtype::BF16, &[n as u64], u16s(&vals))]);
        let fb = open("b", &[t("trunk.w", Dtype::BF16, &[n as u64], u16s(&b))]);
        let g = diff(&fa, &fb, &DiffOptions::default()).group("trunk").unwrap().clone();
        prop_assert_eq!(g.identical_elements, (n - idx.len()) as u64);
        prop_assert_eq!(g.tensors_moved, (!idx.is_empty()) as u64);
    }
}
