//! Interop with the PyPI `safetensors` package (numpy backend): files written by Python diff to
//! the numbers numpy computes, and Python's `safe_open` reads our exported model file.
//! The interpreter is $FLOWGATE_PYTHON or <workspace>/.venv/bin/python; this test fails (never
//! skips) when it or its packages are missing.

mod common;

use std::path::Path;
use std::process::Command;

use ckpt::{checkpoint_dir, diff_files, export, DiffOptions, Dtype};
use common::*;

fn run_oracle(out_dir: &Path, export_file: &Path) -> serde_json::Value {
    let py = python();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/py/safetensors_oracle.py");
    let out = Command::new(&py)
        .arg(&script)
        .arg(out_dir)
        .arg(export_file)
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run the Python oracle {} ({e}); set FLOWGATE_PYTHON or run scripts/test.sh, \
                 which installs numpy and safetensors into .venv",
                py.display()
            )
        });
    assert!(
        out.status.success(),
        "Python oracle failed (needs the numpy and safetensors packages in {}):\n{}",
        py.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("oracle prints one JSON object")
}

#[test]
fn python_written_files_diff_like_numpy_and_python_reads_our_export() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path();
    let model = vec![
        t(
            "trunk.w",
            Dtype::F32,
            &[2, 3],
            f32s(&[1.0, -2.5, 3.25, 0.0, 1e-3, -7.0]),
        ),
        t("instr.emb", Dtype::F32, &[2], f32s(&[0.5, 0.25])),
        t(
            "head.steps",
            Dtype::I64,
            &[2],
            [3i64, -4].iter().flat_map(|x| x.to_le_bytes()).collect(),
        ),
    ];
    write_iter(run, 40, &model);
    let exported = run.join("policy.safetensors");
    export(&checkpoint_dir(run, 40), &exported).unwrap();

    let o = run_oracle(run, &exported);

    // 1. Python-written pair against numpy's own count.
    diff_agrees_with_numpy(run, &o);
    // 2. Our export, read by Python.
    export_reads_back_in_python(&o);
}

/// Our diff of the pair Python wrote, group by group against numpy's counts and norms.
fn diff_agrees_with_numpy(run: &Path, o: &serde_json::Value) {
    let r = diff_files(
        &run.join("a.safetensors"),
        &run.join("b.safetensors"),
        &DiffOptions::default(),
    )
    .unwrap();
    let expect = o["expect"].as_object().unwrap();
    assert!(expect.len() >= 4);
    for (name, e) in expect {
        let g = r.group(name).unwrap_or_else(|| panic!("no group {name}"));
        assert_eq!(g.tensors, e["tensors"].as_u64().unwrap(), "{name} tensors");
        assert_eq!(
            g.tensors_moved,
            e["moved"].as_u64().unwrap(),
            "{name} moved"
        );
        assert_eq!(
            g.elements,
            e["elements"].as_u64().unwrap(),
            "{name} elements"
        );
        assert_eq!(
            g.identical_elements,
            e["identical"].as_u64().unwrap(),
            "{name} identical"
        );
        let want = e["rel"].as_f64().unwrap();
        let got = g.rel_frobenius.unwrap();
        assert!(
            (got - want).abs() <= 1e-12 * want.max(1e-300),
            "{name}: {got} vs numpy {want}"
        );
    }
    assert_eq!(
        r.group("frozen").unwrap().identical_element_pct,
        Some(100.0)
    );
    assert!(r.group("trunk").unwrap().tensors_moved == 2);
    let only_a: Vec<_> = r.only_in_a.iter().map(|t| t.name.as_str()).collect();
    let only_b: Vec<_> = r.only_in_b.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(
        (only_a.as_slice(), only_b.as_slice()),
        (&["unmatched.x"][..], &["only_b.y"][..])
    );
}

/// What Python read from our export: the metadata, dtypes, shapes and values.
fn export_reads_back_in_python(o: &serde_json::Value) {
    let ex = &o["export"];
    assert_eq!(ex["metadata"]["flowgate.export.format"], "flowgate-export");
    assert_eq!(ex["metadata"]["flowgate.export.iteration"], "40");
    let w = &ex["tensors"]["trunk.w"];
    assert_eq!(w["dtype"], "float32");
    assert_eq!(w["shape"], serde_json::json!([2, 3]));
    assert_eq!(
        w["values"],
        serde_json::json!([1.0, -2.5, 3.25, 0.0, 0.0010000000474974513, -7.0])
    );
    assert_eq!(
        ex["tensors"]["head.steps"]["values"],
        serde_json::json!([3, -4])
    );
    assert_eq!(ex["tensors"]["instr.emb"]["dtype"], "float32");
}
