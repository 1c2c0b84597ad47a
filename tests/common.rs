//! Shared helpers for the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A fresh, empty temporary folder for test `name` (one per name, replaced by the next run of
/// the suite, so that runs do not pile up copies of large outputs).
pub fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join("ehva-it").join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs the `ehva` binary with `args` from the repository root.
pub fn ehva<I, S>(args: I) -> Output
where
    I: IntoIterator<Item = S>,
    S: AsRef<std::ffi::OsStr>,
{
    Command::new(env!("CARGO_BIN_EXE_ehva"))
        .current_dir(root())
        .args(args)
        .output()
        .expect("run ehva")
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Copies a dataset folder (dataset.toml and runs/) to `dst`.
pub fn copy_dataset(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst.join("runs")).unwrap();
    std::fs::copy(src.join("dataset.toml"), dst.join("dataset.toml")).unwrap();
    for e in std::fs::read_dir(src.join("runs")).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), dst.join("runs").join(e.file_name())).unwrap();
    }
}
