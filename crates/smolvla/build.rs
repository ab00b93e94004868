include!("../../build-support/torch_rpath.rs");
fn main() {
    check_torch_version();
    emit_torch_rpath();
    export_mkl_dispatch("benches");
}
