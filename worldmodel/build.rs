//! Makes libtorch (linked dynamically by torch-sys) findable at run time without
//! LD_LIBRARY_PATH: an rpath to the folder torch-sys linked against (`DEP_TCH_LIBTORCH_LIB`,
//! from `LIBTORCH` in `.cargo/config.toml`, installed by `scripts/install_libtorch.sh`), plus a
//! native search path inside OUT_DIR so Cargo puts it on the library path of `cargo run/test`
//! for every crate that depends on `worldmodel`.
//!
//! With the `cuda` feature, libtorch_cuda is forced into the needed libraries: rustc links
//! `--as-needed`, and nothing references libtorch_cuda's symbols directly, so without this
//! `tch::Cuda::is_available()` is false even on a GPU host.

use std::path::{Path, PathBuf};

fn main() {
    println!("cargo::rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    println!("cargo::rerun-if-changed=build.rs");
    let Some(dir) = std::env::var_os("DEP_TCH_LIBTORCH_LIB").map(PathBuf::from) else {
        println!("cargo::warning=torch-sys did not report DEP_TCH_LIBTORCH_LIB; binaries need LD_LIBRARY_PATH");
        return;
    };
    println!("cargo::rustc-link-arg=-Wl,-rpath,{}", dir.display());
    if std::env::var_os("CARGO_FEATURE_CUDA").is_some() {
        println!("cargo::rustc-link-arg=-Wl,--no-as-needed");
        println!("cargo::rustc-link-arg=-ltorch_cuda");
        println!("cargo::rustc-link-arg=-Wl,--as-needed");
    }
    let out = PathBuf::from(std::env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    let runtime = out.join("libtorch-runtime");
    // libtorch_cpu finds the CUDA runtime wheels through `$ORIGIN/../../nvidia/cu13/lib`, and
    // `$ORIGIN` is the folder it was loaded from: link those libraries next to it as well.
    let cuda_runtime = dir.join("../../nvidia/cu13/lib");
    for folder in [dir.as_path(), cuda_runtime.as_path()] {
        if !folder.is_dir() {
            continue;
        }
        if let Err(e) = link_folder(folder, &runtime) {
            println!(
                "cargo::warning=could not link libtorch into {}: {e}",
                runtime.display()
            );
            return;
        }
    }
    println!("cargo::rustc-link-search=native={}", runtime.display());
}

/// Links every shared library of `lib` into `folder` (Cargo only keeps search paths inside the
/// target folder on the run-time library path).
fn link_folder(lib: &Path, folder: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(folder)?;
    for entry in std::fs::read_dir(lib)? {
        let entry = entry?;
        let name = entry.file_name();
        if !name.to_string_lossy().contains(".so") {
            continue;
        }
        let link = folder.join(&name);
        if std::fs::symlink_metadata(&link).is_ok() {
            std::fs::remove_file(&link)?;
        }
        std::os::unix::fs::symlink(entry.path(), &link)?;
    }
    Ok(())
}
