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
}
