//! Embeds rpaths to the MuJoCo library folder and to libtorch's (`.cargo/config.toml`,
//! `scripts/install_mujoco.sh`, `scripts/install_libtorch.sh`) in the extension module, so
//! `import sonotwin` finds them without LD_LIBRARY_PATH, as `target/*/sonotwin` does.
use std::path::Path;

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    println!("cargo::rerun-if-env-changed=LIBTORCH");
    println!("cargo::rerun-if-changed=build.rs");
    if let Some(d) = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR") {
        println!(
            "cargo::rustc-link-arg=-Wl,-rpath,{}",
            Path::new(&d).display()
        );
    }
    if let Some(d) = std::env::var_os("LIBTORCH") {
        println!(
            "cargo::rustc-link-arg=-Wl,-rpath,{}",
            Path::new(&d).join("lib").display()
        );
    }
}
