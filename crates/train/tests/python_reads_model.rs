//! Python's `safetensors.safe_open` (the PyPI package, numpy backend) reads the model file the
//! trainer writes: the same tensor names, dtypes, shapes and values, and our metadata. Uses
//! $FLOWGATE_PYTHON or <workspace>/.venv/bin/python; fails, never skips, when it is missing.

use std::path::PathBuf;
use std::process::Command;

use policy::optim::Precision;
use train::model::PolicyModel;

fn python() -> PathBuf {
    std::env::var_os("FLOWGATE_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python"))
}

const SCRIPT: &str = r#"
import json, sys
from safetensors import safe_open
out = {}
with safe_open(sys.argv[1], framework="numpy") as f:
    out["metadata"] = f.metadata()
    out["tensors"] = {}
    for k in f.keys():
        t = f.get_tensor(k)
        out["tensors"][k] = {"dtype": str(t.dtype), "shape": list(t.shape), "sum": float(t.astype("float64").sum())}
print(json.dumps(out))
"#;

#[test]
fn python_safe_open_reads_our_model_file() {
    for precision in [Precision::Fp32, Precision::Bf16Inplace] {
        let cfg = policy::PolicyConfig {
            obs_dim: 4,
            act_dim: 2,
            hidden: 16,
            depth: 1,
            prefix_dim: 8,
            value_hidden: vec![8],
            ..Default::default()
        };
        let model = PolicyModel::new(&cfg, precision, 1).unwrap();
        let bytes = model.to_bytes(&[]).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("model.safetensors");
        std::fs::write(&file, &bytes).unwrap();
        let py = python();
        if precision == Precision::Bf16Inplace {
            // numpy has no bfloat16: check the header with the pure-Python reader instead.
            let hdr = Command::new(&py)
                .args(["-c", "import json,struct,sys; b=open(sys.argv[1],'rb').read(); n=struct.unpack('<Q',b[:8])[0]; h=json.loads(b[8:8+n]); print(json.dumps({k:v['dtype'] for k,v in h.items() if k!='__metadata__'}))"])
                .arg(&file)
                .output()
                .unwrap_or_else(|e| panic!("cannot run {} ({e}); run scripts/test.sh", py.display()));
            assert!(
                hdr.status.success(),
                "{}",
                String::from_utf8_lossy(&hdr.stderr)
            );
            let d: serde_json::Value = serde_json::from_slice(&hdr.stdout).unwrap();
            assert_eq!(d["trunk.l0.weight"], "BF16");
            assert_eq!(
                d["instr.embed"], "BF16",
                "frozen parts are stored as the regime says"
            );
            continue;
        }
        let out = Command::new(&py)
            .args(["-c", SCRIPT])
            .arg(&file)
            .output()
            .unwrap_or_else(|e| panic!("cannot run {} ({e}); run scripts/test.sh", py.display()));
        assert!(
            out.status.success(),
            "Python could not read our model file (needs safetensors and numpy in {}):\n{}",
            py.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["metadata"]["flowgate.format"], "flowgate.model/1");
        assert_eq!(v["metadata"]["flowgate.precision"], "fp32");
        let named = model.named();
        assert_eq!(v["tensors"].as_object().unwrap().len(), named.len());
        for (name, t) in named {
            let p = &v["tensors"][&name];
            assert_eq!(p["dtype"], "float32", "{name}");
            assert_eq!(p["shape"], serde_json::json!(t.size()), "{name}");
            let sum = t
                .to_kind(tch::Kind::Double)
                .sum(tch::Kind::Double)
                .double_value(&[]);
            assert!(
                (p["sum"].as_f64().unwrap() - sum).abs() <= 1e-9 * (1.0 + sum.abs()),
                "{name}"
            );
        }
    }
}
