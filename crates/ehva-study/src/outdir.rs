//! Output folders that appear whole or not at all: a failed run overwrites nothing.
//!
//! Everything is written into a staging folder beside the target; only when the closure
//! succeeds is the earlier output (if any) moved aside and the staging folder renamed into
//! place. A target that exists and does not look like an earlier ehva output is refused.

use std::path::{Path, PathBuf};

use crate::{Error, Result};

/// Marker files that identify a folder as ehva output (safe to replace).
const MARKERS: &[&str] = &[
    "dataset.toml",
    "index.html",
    "fit.json",
    "metrics.json",
    "summary.md",
];

/// The (created) parent folder of `path` and its file name, for staging siblings.
fn parent_and_name(path: &Path) -> Result<(PathBuf, String)> {
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&parent).map_err(|e| io(&parent, "cannot create", e))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    Ok((parent, name))
}

/// Refuses a target folder that exists and is not an earlier ehva output (bad input): call
/// it before long work, so that a run is not spent on output it cannot write.
pub fn check_target(target: &Path) -> Result<()> {
    if target.exists() {
        let is_ours = target.is_dir()
            && (std::fs::read_dir(target)
                .map(|mut d| d.next().is_none())
                .unwrap_or(false)
                || MARKERS.iter().any(|m| target.join(m).exists()));
        if !is_ours {
            return Err(Error::Input(format!(
                "{}: exists and is not an earlier ehva output; refusing to replace it",
                target.display()
            )));
        }
    }
    Ok(())
}

fn io(path: &Path, what: &'static str, source: std::io::Error) -> Error {
    Error::Io {
        path: path.to_path_buf(),
        what,
        source,
    }
}

/// Runs `fill(staging)` and moves the staging folder to `target` on success.
pub fn write_atomically<F>(target: &Path, fill: F) -> Result<()>
where
    F: FnOnce(&Path) -> Result<()>,
{
    check_target(target)?;
    let (parent, name) = parent_and_name(target)?;
    let staging = parent.join(format!(".{name}.staging-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&staging);
    std::fs::create_dir_all(&staging).map_err(|e| io(&staging, "cannot create", e))?;
    if let Err(e) = fill(&staging) {
        let _ = std::fs::remove_dir_all(&staging);
        return Err(e);
    }
    let old = parent.join(format!(".{name}.old-{}", std::process::id()));
    if target.exists() {
        std::fs::rename(target, &old).map_err(|e| io(target, "cannot move aside", e))?;
    }
    if let Err(e) = std::fs::rename(&staging, target) {
        if old.exists() {
            let _ = std::fs::rename(&old, target);
        }
        return Err(io(target, "cannot move output into place", e));
    }
    let _ = std::fs::remove_dir_all(&old);
    Ok(())
}

/// Writes one file atomically (temporary sibling, then rename).
pub fn write_file_atomically(path: &Path, contents: &[u8]) -> Result<()> {
    let (parent, name) = parent_and_name(path)?;
    let tmp = parent.join(format!(".{name}.tmp-{}", std::process::id()));
    std::fs::write(&tmp, contents).map_err(|e| io(&tmp, "cannot write", e))?;
    std::fs::rename(&tmp, path).map_err(|e| io(path, "cannot write", e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ehva-outdir-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn failed_fill_leaves_earlier_output_untouched() {
        let root = tmp("fail");
        let out = root.join("out");
        write_atomically(&out, |d| Ok(std::fs::write(d.join("dataset.toml"), "v1")?)).unwrap();
        let r = write_atomically(&out, |d| {
            std::fs::write(d.join("dataset.toml"), "v2")?;
            Err(Error::Unfinished("boom".into()))
        });
        assert!(r.is_err());
        assert_eq!(
            std::fs::read_to_string(out.join("dataset.toml")).unwrap(),
            "v1"
        );
        write_atomically(&out, |d| Ok(std::fs::write(d.join("dataset.toml"), "v3")?)).unwrap();
        assert_eq!(
            std::fs::read_to_string(out.join("dataset.toml")).unwrap(),
            "v3"
        );
        let leftovers: Vec<_> = std::fs::read_dir(&root).unwrap().collect();
        assert_eq!(leftovers.len(), 1, "no staging folders left behind");
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn refuses_to_replace_foreign_folder() {
        let root = tmp("foreign");
        let out = root.join("precious");
        std::fs::create_dir_all(&out).unwrap();
        std::fs::write(out.join("thesis.tex"), "x").unwrap();
        let e = write_atomically(&out, |_| Ok(())).unwrap_err();
        assert!(e.to_string().contains("not an earlier ehva output"), "{e}");
        assert!(out.join("thesis.tex").exists());
        let _ = std::fs::remove_dir_all(&root);
    }
}
