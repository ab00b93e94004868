// Shared by the build scripts of every crate whose binaries or tests link `envs`, and so MuJoCo
// (included with `include!`). mujoco-rs links libmujoco.so from MUJOCO_DYNAMIC_LINK_DIR (set in
// .cargo/config.toml to the folder scripts/setup-mujoco.sh lays out) but gives the binary no
// rpath, so it would not find the library at run time: bake the folder in.
fn emit_mujoco_rpath() {
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
