//! Embeds rpaths to the MuJoCo library folder and to libtorch's (see `.cargo/config.toml`,
//! `scripts/install_mujoco.sh` and `scripts/install_libtorch.sh`), so `target/*/sonotwin` runs
//! without LD_LIBRARY_PATH; and the git commit the binary is built from, which the results store
//! keeps with every run (`SONOTWIN_GIT_COMMIT`).
use std::path::Path;
use std::process::Command;

/// The checked-out commit (12 hex digits) and the git files whose change means another commit.
/// Uncommitted changes are not marked: watching every source file for them would rebuild the
/// application and relink every test on each edit.
fn git_commit() -> Option<(String, Vec<std::path::PathBuf>)> {
    let git = |args: &[&str]| {
        let out = Command::new("git").args(args).output().ok()?;
        out.status
            .success()
            .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
    };
    let commit = git(&["rev-parse", "--short=12", "HEAD"])?;
    let git_dir = std::path::PathBuf::from(git(&["rev-parse", "--git-dir"])?);
    let mut watch = vec![git_dir.join("HEAD"), git_dir.join("packed-refs")];
    if let Some(r) = git(&["symbolic-ref", "-q", "HEAD"]) {
        watch.push(git_dir.join(r));
    }
    Some((commit, watch))
}

fn main() {
    match git_commit() {
        Some((commit, watch)) => {
            println!("cargo::rustc-env=SONOTWIN_GIT_COMMIT={commit}");
            for w in watch.iter().filter(|w| Path::new(w).exists()) {
                println!("cargo::rerun-if-changed={}", w.display());
            }
        }
        None => println!("cargo::rerun-if-changed=build.rs"),
    }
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
