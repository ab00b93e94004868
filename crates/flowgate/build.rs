include!("../../build-support/torch_rpath.rs");
include!("../../build-support/mujoco_rpath.rs");
fn main() {
    emit_torch_rpath();
    emit_mujoco_rpath();
    export_mkl_dispatch("bins");
}
