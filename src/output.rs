//! Output paths the user names (`--out`, `--record`, `--report`): checked before any work starts,
//! written so that nothing the path already points at is destroyed.
//!
//! - A regular file (or a new path) is written atomically: a temporary file beside it, then a
//!   rename, so a crash never leaves half a results file over a good one. An existing file keeps
//!   its permission bits.
//! - A symbolic link is followed: the file it names is replaced, the link stays a link.
//! - A FIFO, character device or socket is written through (opened and written in place): the
//!   rename would put a regular file where the device was (`--out /dev/null` as root would replace
//!   the system's `/dev/null`).
//! - A directory, a path under a regular file, or a folder that cannot be written is refused with
//!   an error naming the flag and the path, before the first trial rather than after the last.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use serde::Serialize;

/// What an output path points at, decided when it is checked.
#[derive(Clone, Debug, PartialEq, Eq)]
enum Target {
    /// A regular file, or nothing yet: written by temporary file and rename.
    Replace {
        /// Permission bits to keep (the existing file's), `None` for a new file.
        mode: Option<u32>,
    },
    /// A FIFO, character or block device, or socket: written in place.
    WriteThrough,
}

/// An output path that passed [`OutputPath::check`]: writable, and not a directory.
#[derive(Clone, Debug)]
pub struct OutputPath {
    /// The flag the user gave it with, for messages (`--out`).
    flag: &'static str,
    /// As the user wrote it.
    given: PathBuf,
    /// The file to write: `given` with symbolic links resolved.
    resolved: PathBuf,
    target: Target,
}

impl OutputPath {
    /// Checks `path` for writing results later; `flag` names it in errors (`"--out"`).
    pub fn check(flag: &'static str, path: &Path) -> Result<OutputPath> {
        let err = |what: String| anyhow!("{flag} {}: {what}", path.display());
        if path.as_os_str().is_empty() {
            return Err(err("expected a file path".into()));
        }
        let resolved = resolve_links(path).map_err(|e| err(e.to_string()))?;
        let target = match std::fs::metadata(&resolved) {
            Ok(meta) => {
                let kind = meta.file_type();
                if kind.is_dir() {
                    return Err(err("is a directory; expected a file path".into()));
                }
                if kind.is_file() {
                    // Opening for writing without truncating checks permission and keeps the data.
                    OpenOptions::new()
                        .write(true)
                        .open(&resolved)
                        .map_err(|e| err(format!("cannot be written ({e})")))?;
                    check_folder_writable(&resolved).map_err(|e| err(e.to_string()))?;
                    Target::Replace {
                        mode: Some(mode_of(&meta)),
                    }
                } else {
                    // Not opened here: opening a FIFO for writing waits for a reader.
                    Target::WriteThrough
                }
            }
            Err(e) if missing(&e) => {
                check_folder_writable(&resolved).map_err(|e| err(e.to_string()))?;
                Target::Replace { mode: None }
            }
            Err(e) => return Err(err(format!("cannot be inspected ({e})"))),
        };
        Ok(OutputPath {
            flag,
            given: path.to_path_buf(),
            resolved,
            target,
        })
    }

    /// [`OutputPath::check`] of an optional flag: `None` when the flag was not given.
    pub fn check_optional(flag: &'static str, path: Option<&Path>) -> Result<Option<OutputPath>> {
        path.map(|p| OutputPath::check(flag, p)).transpose()
    }

    /// The path as the user gave it.
    pub fn path(&self) -> &Path {
        &self.given
    }

    /// Writes `value` as pretty JSON with a final newline.
    pub fn write_json<T: Serialize>(&self, value: &T) -> Result<()> {
        let mut bytes = serde_json::to_vec_pretty(value)?;
        bytes.push(b'\n');
        self.write_bytes(&bytes)
    }

    /// Writes `bytes` (see the module documentation for how each kind of target is written).
    pub fn write_bytes(&self, bytes: &[u8]) -> Result<()> {
        let ctx = || format!("{} {}", self.flag, self.given.display());
        match self.target {
            Target::WriteThrough => {
                let mut f = OpenOptions::new()
                    .write(true)
                    .open(&self.resolved)
                    .with_context(ctx)?;
                f.write_all(bytes).with_context(ctx)?;
                f.flush().with_context(ctx)
            }
            Target::Replace { mode } => {
                write_replacing(&self.resolved, bytes, mode).with_context(ctx)
            }
        }
    }
}

/// `path` with every symbolic link along it resolved, the last component included, so the file a
/// link names is the one written. A dangling link resolves to the path it names.
fn resolve_links(path: &Path) -> Result<PathBuf> {
    let mut current = path.to_path_buf();
    for _ in 0..40 {
        match std::fs::symlink_metadata(&current) {
            Ok(m) if m.file_type().is_symlink() => {
                let target = std::fs::read_link(&current)
                    .with_context(|| format!("cannot read the link {}", current.display()))?;
                current = match current.parent() {
                    Some(dir) if target.is_relative() => dir.join(target),
                    _ => target,
                };
            }
            _ => return Ok(current),
        }
    }
    bail!("too many levels of symbolic links")
}

/// The nearest existing folder above `file` must be a folder (not a file) that we can create
/// files in; missing folders between it and `file` are created when the file is written.
fn check_folder_writable(file: &Path) -> Result<()> {
    let mut dir = parent_dir(file);
    loop {
        match std::fs::metadata(&dir) {
            Ok(m) if m.is_dir() => break,
            Ok(_) => bail!("{} is a file, not a folder", dir.display()),
            Err(e) if missing(&e) => {
                dir = parent_dir(&dir);
            }
            Err(e) => bail!("cannot inspect {} ({e})", dir.display()),
        }
    }
    // The only reliable test of "can create files here" (permissions, read-only mounts, /proc).
    let probe = dir.join(format!(".sonotwin-write-check-{}", std::process::id()));
    match File::create(&probe) {
        Ok(_) => {
            let _ = std::fs::remove_file(&probe);
            Ok(())
        }
        Err(e) => bail!("cannot create files in {} ({e})", dir.display()),
    }
}

/// Not there, or a component above it is a file: either way the folder check says which.
fn missing(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::NotFound | std::io::ErrorKind::NotADirectory
    )
}

fn parent_dir(p: &Path) -> PathBuf {
    match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        Some(_) => PathBuf::from("."),
        // The root has no parent: stay there (it exists, so the loop ends).
        None => p.to_path_buf(),
    }
}

/// Temporary file in the same folder, synced, then renamed onto `path`. The temporary file is
/// removed if any step fails.
fn write_replacing(path: &Path, bytes: &[u8], mode: Option<u32>) -> Result<()> {
    let dir = parent_dir(path);
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "output".into());
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let written = (|| -> Result<()> {
        let mut f =
            File::create(&tmp).with_context(|| format!("cannot write {}", tmp.display()))?;
        f.write_all(bytes)?;
        if let Some(mode) = mode {
            set_mode(&f, mode)?;
        }
        f.sync_all()?;
        std::fs::rename(&tmp, path)
            .with_context(|| format!("cannot move the new file into {}", path.display()))
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

#[cfg(unix)]
fn mode_of(meta: &std::fs::Metadata) -> u32 {
    use std::os::unix::fs::PermissionsExt;
    meta.permissions().mode() & 0o7777
}

#[cfg(not(unix))]
fn mode_of(_meta: &std::fs::Metadata) -> u32 {
    0
}

#[cfg(unix)]
fn set_mode(f: &File, mode: u32) -> Result<()> {
    use std::os::unix::fs::PermissionsExt;
    f.set_permissions(std::fs::Permissions::from_mode(mode))?;
    Ok(())
}

#[cfg(not(unix))]
fn set_mode(_f: &File, _mode: u32) -> Result<()> {
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_new_file_is_written_and_its_missing_folders_created() {
        let d = tempfile::tempdir().expect("tempdir");
        let p = d.path().join("a/b/out.json");
        let out = OutputPath::check("--out", &p).expect("check");
        out.write_json(&[1, 2]).expect("write");
        assert_eq!(
            std::fs::read_to_string(&p).expect("read"),
            "[\n  1,\n  2\n]\n"
        );
        let leftovers: Vec<_> = std::fs::read_dir(d.path().join("a/b"))
            .expect("dir")
            .collect();
        assert_eq!(leftovers.len(), 1, "no temporary files left behind");
    }

    #[cfg(unix)]
    #[test]
    fn an_existing_file_keeps_its_mode() {
        use std::os::unix::fs::PermissionsExt;
        let d = tempfile::tempdir().expect("tempdir");
        let p = d.path().join("out.json");
        std::fs::write(&p, "old").expect("write");
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).expect("chmod");
        OutputPath::check("--out", &p)
            .expect("check")
            .write_json(&1)
            .expect("write");
        let meta = std::fs::metadata(&p).expect("meta");
        assert_eq!(meta.permissions().mode() & 0o777, 0o600);
        assert_eq!(std::fs::read_to_string(&p).expect("read"), "1\n");
    }

    #[cfg(unix)]
    #[test]
    fn a_symlink_stays_a_link_and_its_target_is_written() {
        let d = tempfile::tempdir().expect("tempdir");
        let target = d.path().join("real.json");
        std::fs::write(&target, "old").expect("write");
        let link = d.path().join("link.json");
        std::os::unix::fs::symlink("real.json", &link).expect("symlink");
        OutputPath::check("--out", &link)
            .expect("check")
            .write_json(&7)
            .expect("write");
        assert!(std::fs::symlink_metadata(&link)
            .expect("meta")
            .file_type()
            .is_symlink());
        assert_eq!(std::fs::read_to_string(&target).expect("read"), "7\n");
    }

    #[cfg(unix)]
    #[test]
    fn a_device_is_written_through_not_replaced() {
        // /dev/null is a character device on every unix; writing through leaves it one.
        let p = Path::new("/dev/null");
        let out = OutputPath::check("--out", p).expect("check");
        assert_eq!(out.target, Target::WriteThrough);
        out.write_json(&1).expect("write");
        let meta = std::fs::metadata(p).expect("meta");
        assert!(!meta.file_type().is_file());
    }

    #[test]
    fn a_directory_or_a_path_under_a_file_is_refused_up_front() {
        let d = tempfile::tempdir().expect("tempdir");
        let e = OutputPath::check("--out", d.path()).expect_err("a directory");
        assert!(e.to_string().contains("is a directory"), "{e}");
        let file = d.path().join("f");
        std::fs::write(&file, "x").expect("write");
        let e = OutputPath::check("--out", &file.join("x.json")).expect_err("under a file");
        assert!(e.to_string().contains("is a file, not a folder"), "{e}");
        assert!(e.to_string().starts_with("--out "), "{e}");
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn a_folder_without_write_access_is_refused_up_front() {
        let e = OutputPath::check("--out", Path::new("/proc/x.json")).expect_err("/proc");
        assert!(
            e.to_string().contains("cannot create files in /proc"),
            "{e}"
        );
    }
}
