// Shared by the build scripts of every crate that links libtorch (included with `include!`).
// rustc's default `--as-needed` and the absence of an rpath mean a binary linked against the
// PyPI wheel's libtorch would not find it at run time; torch-sys exports the wheel's lib folder
// as DEP_TCH_LIBTORCH_LIB to crates that depend on it directly, and we bake it in as an rpath.
#[allow(dead_code)]
fn emit_torch_rpath() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    if let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
        if std::env::var_os("CARGO_FEATURE_CUDA").is_some() {
            println!("cargo:rustc-link-arg=-Wl,--no-as-needed");
            println!("cargo:rustc-link-arg=-ltorch");
            println!("cargo:rustc-link-arg=-ltorch_cuda");
            println!("cargo:rustc-link-arg=-Wl,--as-needed");
        }
    }
}

// tch 0.26 is built for libtorch 2.13.0, and torch-sys skips its own version check when LIBTORCH
// points at a Python wheel's folder: check it here so a wrong wheel fails the build, not a run.
#[allow(dead_code)]
fn check_torch_version() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    let Some(dir) = std::env::var_os("LIBTORCH") else { return };
    let file = std::path::Path::new(&dir).join("version.py");
    let Ok(text) = std::fs::read_to_string(&file) else { return };
    let version = text
        .lines()
        .find_map(|l| l.strip_prefix("__version__ = '"))
        .map(|v| v.trim_end_matches('\'').split('+').next().unwrap_or("").to_string())
        .unwrap_or_default();
    if version != "2.13.0" {
        panic!(
            "{} says torch {version:?}; tch 0.26 needs libtorch 2.13.0 (run scripts/setup.sh)",
            file.display()
        );
    }
}

// For a crate that links libtorch only through a dependency (no `tch`/`torch-sys` of its own, so
// no DEP_TCH_LIBTORCH_LIB): the rpath of the libtorch that `.cargo/config.toml`'s LIBTORCH names.
#[allow(dead_code)]
fn emit_torch_rpath_from_env() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    if let Some(dir) = std::env::var_os("LIBTORCH") {
        let lib = std::path::Path::new(&dir).join("lib");
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    }
}

// Exports `mkl_serv_intel_cpu_true` (defined by `policy::mkl_dispatch!()` in the target's crate
// root) from the executables of `targets` (`bins`, `benches`, …) so that MKL inside libtorch_cpu
// calls it instead of its own (policy/src/cpu.rs).
#[allow(dead_code)]
fn export_mkl_dispatch(targets: &str) {
    println!("cargo:rustc-link-arg-{targets}=-Wl,--export-dynamic-symbol=mkl_serv_intel_cpu_true");
}
