include!("../../build-support/torch_rpath.rs");
// `campaign` uses no tensor code, but its test binaries link libtorch through `train` (for
// `train::Config`): give them the rpath the other crates' binaries get.
fn main() {
    emit_torch_rpath_from_env();
}
