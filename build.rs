//! Embeds rpaths to the MuJoCo library folder and to libtorch's (see `.cargo/config.toml`,
//! `scripts/install_mujoco.sh` and `scripts/install_libtorch.sh`), so `target/*/sonotwin` runs
//! without LD_LIBRARY_PATH.
fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    println!("cargo::rerun-if-env-changed=LIBTORCH");
    if let Some(d) = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR") {
        println!(
            "cargo::rustc-link-arg=-Wl,-rpath,{}",
            std::path::Path::new(&d).display()
        );
    }
    if let Some(d) = std::env::var_os("LIBTORCH") {
        println!(
            "cargo::rustc-link-arg=-Wl,-rpath,{}",
            std::path::Path::new(&d).join("lib").display()
        );
    }
    // `--features cuda`: keep libtorch_cuda among the binary's needed libraries (rustc links
    // --as-needed and nothing calls into it by name, so CUDA would read as unavailable).
    if std::env::var_os("CARGO_FEATURE_CUDA").is_some() {
        println!("cargo::rustc-link-arg=-Wl,--no-as-needed");
        println!("cargo::rustc-link-arg=-ltorch_cuda");
        println!("cargo::rustc-link-arg=-Wl,--as-needed");
    }
}
