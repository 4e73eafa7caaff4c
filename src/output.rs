//! Output directories written atomically: everything goes into a hidden sibling directory,
//! which is renamed into place only when complete, so a crash or an error leaves either the
//! old directory or the new one, never half of one.

use std::path::{Path, PathBuf};

/// Errors of preparing or committing an output directory.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error("output directory {path} cannot be used: {why}")]
    Refused { path: PathBuf, why: String },
    #[error("I/O error on {path}: {message}")]
    Io { path: PathBuf, message: String },
}

fn io_err(path: &Path, e: std::io::Error) -> OutputError {
    OutputError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// A directory being written: files go under [`StagedDir::path`]; [`StagedDir::commit`] puts
/// it in place of `out`. Dropped without a commit, the staging directory is removed.
#[derive(Debug)]
pub struct StagedDir {
    out: PathBuf,
    tmp: PathBuf,
    old: PathBuf,
    committed: bool,
}

impl StagedDir {
    /// Refuses an `out` that is a file, or a non-empty directory unless `force`; checks that
    /// the parent is writable by creating the staging directory there.
    pub fn begin(out: &Path, force: bool) -> Result<Self, OutputError> {
        if out.exists() {
            if !out.is_dir() {
                return Err(OutputError::Refused {
                    path: out.to_path_buf(),
                    why: "it exists and is not a directory".into(),
                });
            }
            let non_empty = std::fs::read_dir(out)
                .map_err(|e| io_err(out, e))?
                .next()
                .is_some();
            if non_empty && !force {
                return Err(OutputError::Refused {
                    path: out.to_path_buf(),
                    why: "it exists and is not empty (use --force to replace it)".into(),
                });
            }
        }
        let parent = match out.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        if !parent.is_dir() {
            return Err(OutputError::Refused {
                path: out.to_path_buf(),
                why: format!("its parent {} is not a directory", parent.display()),
            });
        }
        let name = out
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "out".into());
        let pid = std::process::id();
        let tmp = parent.join(format!(".{name}.tmp-{pid}"));
        let old = parent.join(format!(".{name}.old-{pid}"));
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).map_err(|e| io_err(&tmp, e))?;
        }
        std::fs::create_dir(&tmp).map_err(|e| OutputError::Refused {
            path: out.to_path_buf(),
            why: format!("cannot write in {}: {e}", parent.display()),
        })?;
        Ok(Self {
            out: out.to_path_buf(),
            tmp,
            old,
            committed: false,
        })
    }

    /// Where the files go until the commit.
    pub fn path(&self) -> &Path {
        &self.tmp
    }

    /// Where the directory will be.
    pub fn target(&self) -> &Path {
        &self.out
    }

    /// Moves the staged directory into place; an existing (empty or forced) one is moved
    /// aside first and deleted only once the new one is in place.
    pub fn commit(mut self) -> Result<PathBuf, OutputError> {
        if self.out.exists() {
            std::fs::rename(&self.out, &self.old).map_err(|e| io_err(&self.out, e))?;
        }
        if let Err(e) = std::fs::rename(&self.tmp, &self.out) {
            if self.old.exists() {
                let _ = std::fs::rename(&self.old, &self.out);
            }
            return Err(io_err(&self.out, e));
        }
        self.committed = true;
        if self.old.exists() {
            std::fs::remove_dir_all(&self.old).map_err(|e| io_err(&self.old, e))?;
        }
        Ok(self.out.clone())
    }
}

impl Drop for StagedDir {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.tmp);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_write_leaves_the_old_directory_and_no_staging() {
        let root = std::env::temp_dir().join(format!("mosaicnav-out-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(root.join("out")).unwrap();
        std::fs::write(root.join("out/old.txt"), "old").unwrap();
        // Not empty: refused without force.
        assert!(matches!(
            StagedDir::begin(&root.join("out"), false),
            Err(OutputError::Refused { .. })
        ));
        // Forced but dropped before the commit (an error midway): the old one stays.
        {
            let staged = StagedDir::begin(&root.join("out"), true).unwrap();
            std::fs::write(staged.path().join("new.txt"), "new").unwrap();
        }
        assert!(root.join("out/old.txt").exists());
        assert_eq!(
            std::fs::read_dir(&root).unwrap().count(),
            1,
            "staging left behind"
        );
        // Committed: replaced.
        let staged = StagedDir::begin(&root.join("out"), true).unwrap();
        std::fs::write(staged.path().join("new.txt"), "new").unwrap();
        staged.commit().unwrap();
        assert!(root.join("out/new.txt").exists() && !root.join("out/old.txt").exists());
        assert_eq!(std::fs::read_dir(&root).unwrap().count(), 1);
        let _ = std::fs::remove_dir_all(&root);
    }
}
