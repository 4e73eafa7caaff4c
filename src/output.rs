//! Outputs written atomically, and never at the cost of anything the program did not write.
//!
//! A directory output (a map, a survey, a mission, the demo) is written into a hidden staging
//! sibling `.NAME.tmp-PID` and put in place only when complete ([`StagedDir`]); a file output
//! (a `.npy` grid, a figure) is written to a unique temporary name beside it and renamed
//! ([`write_file`]). The rules, which README's "Safety" section states for users:
//!
//! 1. **Only our own outputs are replaced.** An existing non-empty directory is replaced only
//!    with `force`, and only when it is recognisably an output of the same kind
//!    ([`OutputKind`]): one of its marker files parses as ours and every entry in it is a file
//!    or folder that kind writes. Anything else is refused with the unexpected entries named.
//!    An existing file is replaced only when it is of the format we would write there.
//! 2. **The run's inputs are never inside what is replaced**: frames inside the map folder,
//!    a world image inside the survey folder, an output file that is one of the inputs.
//! 3. **One writer at a time.** `.NAME.lock` in the parent is locked (advisory, `flock`) from
//!    [`StagedDir::begin`] to the end of the commit, so of two runs into one folder the second
//!    fails at once with a clear message instead of one map silently winning.
//! 4. **The commit re-checks and swaps.** At commit time the destination is checked again
//!    (it may have appeared or changed during the run); the staging folder then takes its
//!    place by an atomic exchange (`renameat2(RENAME_EXCHANGE)` on Linux; two renames where
//!    the OS or file system has no exchange), so the destination is at every instant either
//!    the complete old output or the complete new one. The old one is then deleted entry by
//!    entry, only the entries of its kind.
//! 5. **Interrupted runs are cleaned up by the next one.** A killed run leaves its staging
//!    folder (and after the two-rename fallback possibly the old output, moved aside as
//!    `.NAME.old-PID`). The next run into the same destination, holding the lock, removes
//!    the stale staging folders of runs whose process is gone, and puts a moved-aside old
//!    output back when the destination is missing.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Errors of preparing or committing an output.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// The output cannot be used as asked (it holds something else, or `--force` is missing).
    #[error("output {path} cannot be used: {why}")]
    Refused {
        /// The output.
        path: PathBuf,
        /// Why, in words.
        why: String,
    },
    /// Another run holds the output's lock.
    #[error(
        "output {path} is busy: another mosaicnav run (pid {holder}) is writing it; wait for it to finish or choose another output"
    )]
    Busy {
        /// The output.
        path: PathBuf,
        /// The holder's pid, as its lock file says.
        holder: String,
    },
    /// Preparing or committing the output failed.
    #[error("I/O error on {path}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The folder an output goes into does not let us create anything in it.
    #[error("output {path} cannot be used: cannot write in {dir}")]
    NotWritable {
        /// The output.
        path: PathBuf,
        /// The folder it goes into.
        dir: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
}

fn io_err(path: &Path, source: std::io::Error) -> OutputError {
    OutputError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn refused(path: &Path, why: impl Into<String>) -> OutputError {
    OutputError::Refused {
        path: path.to_path_buf(),
        why: why.into(),
    }
}

/// What one kind of output directory holds: how to recognise it as ours, and which entries
/// are ours to replace. Each stage that writes a directory defines its own (the map's in
/// `mosaic::map`, the survey's in `sim::survey`, ...).
#[derive(Debug)]
pub struct OutputKind {
    /// What the directory is, for messages ("map", "survey").
    pub what: &'static str,
    /// Files that prove the directory is ours: a path inside it and the top-level JSON keys
    /// our file always has. One of them must be present and valid (a folder that holds only
    /// names we write, but none of these, could still be a user's).
    pub markers: &'static [(&'static str, &'static [&'static str])],
    /// File names we write.
    pub files: &'static [&'static str],
    /// Numbered file names we write: (prefix, suffix) with only ASCII digits between.
    pub numbered: &'static [(&'static str, &'static str)],
    /// Sub-directories we write, each an output of its own kind.
    pub dirs: &'static [(&'static str, &'static OutputKind)],
    /// Sub-directories named by ASCII digits only (an XYZ pyramid's zoom levels and tile
    /// columns), each of this kind. They carry no marker of their own: the top folder's
    /// marker vouches for them, and they must hold nothing but this kind's entries.
    pub numbered_dirs: Option<&'static OutputKind>,
}

impl OutputKind {
    fn owns_file(&self, name: &str) -> bool {
        // Our own temporary names of those files ([`write_file`]'s `.NAME.tmp-PID-N`), as a
        // killed run leaves them.
        let temp_of = name
            .strip_prefix('.')
            .and_then(|n| n.split_once(".tmp-"))
            .filter(|(_, tail)| {
                tail.split('-').count() == 2
                    && tail
                        .split('-')
                        .all(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
            })
            .map(|(file, _)| file);
        if let Some(file) = temp_of {
            return self.owns_file(file);
        }
        self.files.contains(&name)
            || self.numbered.iter().any(|(p, s)| {
                name.len() > p.len() + s.len()
                    && name.starts_with(p)
                    && name.ends_with(s)
                    && name[p.len()..name.len() - s.len()]
                        .bytes()
                        .all(|b| b.is_ascii_digit())
            })
    }

    fn numbered_dir_kind(&self, name: &str) -> Option<&'static OutputKind> {
        self.numbered_dirs
            .filter(|_| !name.is_empty() && name.bytes().all(|b| b.is_ascii_digit()))
    }

    fn sub_kind(&self, name: &str) -> Option<&'static OutputKind> {
        self.dirs.iter().find(|(n, _)| *n == name).map(|(_, k)| *k)
    }

    /// A sub-directory's staging or moved-aside folder (`.NAME.tmp-PID`, `.NAME.old-PID`), as
    /// a killed run leaves it: of the sub-directory's kind.
    fn staging_kind(&self, name: &str) -> Option<&'static OutputKind> {
        self.dirs.iter().find_map(|(sub, kind)| {
            let pid = stale_pid(name, sub, "tmp").or_else(|| stale_pid(name, sub, "old"));
            pid.map(|_| *kind)
        })
    }

    /// A sub-directory's lock file (`.NAME.lock`).
    fn owns_lock(&self, name: &str) -> bool {
        self.dirs
            .iter()
            .any(|(sub, _)| name == format!(".{sub}.lock"))
    }
}

/// The largest marker file read when recognising an output (a map.json of 100,000 frames is
/// well under this).
const MAX_MARKER_BYTES: u64 = 256 << 20;

/// Whether `path` is a JSON object with every one of `keys`.
fn marker_is_ours(path: &Path, keys: &[&str]) -> bool {
    let Ok(meta) = std::fs::symlink_metadata(path) else {
        return false;
    };
    if !meta.is_file() || meta.len() > MAX_MARKER_BYTES {
        return false;
    }
    let Ok(text) = std::fs::read_to_string(path) else {
        return false;
    };
    match serde_json::from_str::<serde_json::Value>(&text) {
        Ok(serde_json::Value::Object(o)) => keys.iter().all(|k| o.contains_key(*k)),
        _ => false,
    }
}

/// The entries of `dir` that are not `kind`'s (relative paths), recursing into its known
/// sub-directories; whether the directory is recognisably ours (a valid marker) is the
/// second value. A directory that cannot be read is reported as an error.
fn foreign_entries(dir: &Path, kind: &OutputKind) -> Result<(Vec<PathBuf>, bool), OutputError> {
    let mut foreign = Vec::new();
    let mut empty = true;
    for entry in std::fs::read_dir(dir).map_err(|e| io_err(dir, e))? {
        let entry = entry.map_err(|e| io_err(dir, e))?;
        empty = false;
        let name = entry.file_name();
        let ty = entry.file_type().map_err(|e| io_err(&entry.path(), e))?;
        let Some(name_str) = name.to_str() else {
            foreign.push(PathBuf::from(&name));
            continue;
        };
        if ty.is_file() && (kind.owns_file(name_str) || kind.owns_lock(name_str)) {
            continue;
        }
        if ty.is_dir()
            && let Some(sub) = kind
                .staging_kind(name_str)
                .or_else(|| kind.numbered_dir_kind(name_str))
        {
            let (inner, _) = foreign_entries(&entry.path(), sub)?;
            foreign.extend(inner.into_iter().map(|p| Path::new(&name).join(p)));
            continue;
        }
        if ty.is_dir()
            && let Some(sub) = kind.sub_kind(name_str)
        {
            let (inner, ours) = foreign_entries(&entry.path(), sub)?;
            let sub_empty = std::fs::read_dir(entry.path())
                .map_err(|e| io_err(&entry.path(), e))?
                .next()
                .is_none();
            foreign.extend(inner.into_iter().map(|p| Path::new(&name).join(p)));
            if !ours && !sub_empty {
                foreign.push(PathBuf::from(&name));
            }
            continue;
        }
        foreign.push(PathBuf::from(&name));
    }
    let ours = empty
        || kind
            .markers
            .iter()
            .any(|(file, keys)| marker_is_ours(&dir.join(file), keys));
    Ok((foreign, ours))
}

/// Checks that `out` may be replaced: absent, an empty directory, or (with `force`) a
/// directory recognisably of `kind` holding nothing but `kind`'s entries, and holding none of
/// `inputs`. Nothing is written. Stages call this before any work so that a refusal costs
/// nothing; [`StagedDir`] calls it again at begin and at commit.
pub fn check_replaceable(
    out: &Path,
    force: bool,
    kind: &OutputKind,
    inputs: &[&Path],
) -> Result<(), OutputError> {
    check_inputs_outside(out, inputs)?;
    let meta = match std::fs::symlink_metadata(out) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotADirectory => {
            return Err(refused(out, "a folder on its path is a file"));
        }
        Err(e) => return Err(io_err(out, e)),
    };
    if meta.file_type().is_symlink() {
        return Err(refused(
            out,
            "it is a symbolic link; give the folder it points to, so that the link itself is not replaced",
        ));
    }
    if !meta.is_dir() {
        return Err(refused(out, "it exists and is not a directory"));
    }
    let non_empty = std::fs::read_dir(out)
        .map_err(|e| io_err(out, e))?
        .next()
        .is_some();
    if !non_empty {
        return Ok(());
    }
    if !force {
        return Err(refused(
            out,
            format!(
                "it exists and is not empty (--force replaces it, if it is a {} mosaicnav wrote)",
                kind.what
            ),
        ));
    }
    let (foreign, ours) = foreign_entries(out, kind)?;
    if !ours {
        let names: Vec<&str> = kind.markers.iter().map(|(f, _)| *f).collect();
        return Err(refused(
            out,
            format!(
                "--force replaces only a {} that mosaicnav wrote, and this folder has no {} of ours; nothing was changed",
                kind.what,
                names.join(" or ")
            ),
        ));
    }
    if !foreign.is_empty() {
        let shown: Vec<String> = foreign
            .iter()
            .take(8)
            .map(|p| p.display().to_string())
            .collect();
        let more = if foreign.len() > 8 {
            format!(" and {} more", foreign.len() - 8)
        } else {
            String::new()
        };
        return Err(refused(
            out,
            format!(
                "it holds files mosaicnav did not write ({}{more}); --force replaces only a {} of ours, so nothing was changed: move them or choose another output",
                shown.join(", "),
                kind.what
            ),
        ));
    }
    Ok(())
}

/// [`check_replaceable`], and that the output can be created where it is to go: for a
/// command to run before any work, so that a refusal costs nothing (an unwritable place like
/// `/proc/x` fails here, not after the survey is rendered). The nearest existing folder on
/// the way to `out` is probed with a directory that is removed at once.
pub fn preflight(
    out: &Path,
    force: bool,
    kind: &OutputKind,
    inputs: &[&Path],
) -> Result<(), OutputError> {
    check_replaceable(out, force, kind, inputs)?;
    let (parent, name) = parent_and_name(out)?;
    let mut existing = parent.as_path();
    while std::fs::symlink_metadata(existing).is_err() {
        existing = match existing.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        if existing == Path::new(".") {
            break;
        }
    }
    if !existing.is_dir() {
        return Err(refused(
            out,
            format!("{} is not a directory", existing.display()),
        ));
    }
    let probe = existing.join(format!(".{name}.probe-{}", std::process::id()));
    std::fs::create_dir(&probe)
        .and_then(|()| std::fs::remove_dir(&probe))
        .map_err(|source| OutputError::NotWritable {
            path: out.to_path_buf(),
            dir: existing.to_path_buf(),
            source,
        })
}

/// `path` made absolute and free of `..` and links as far as it exists (the rest appended),
/// so an input can be compared with an output that does not exist yet.
fn resolved(path: &Path) -> Option<PathBuf> {
    let abs = if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir().ok()?.join(path)
    };
    let mut existing = abs.as_path();
    let mut rest = Vec::new();
    loop {
        if let Ok(c) = existing.canonicalize() {
            let mut out = c;
            for part in rest.iter().rev() {
                out.push(part);
            }
            return Some(out);
        }
        rest.push(existing.file_name()?.to_os_string());
        existing = existing.parent()?;
    }
}

/// Refuses an output that is, or contains, one of the run's inputs.
fn check_inputs_outside(out: &Path, inputs: &[&Path]) -> Result<(), OutputError> {
    let Some(out_abs) = resolved(out) else {
        return Ok(());
    };
    for input in inputs {
        if let Some(inp) = resolved(input)
            && inp.starts_with(&out_abs)
        {
            return Err(refused(
                out,
                format!(
                    "the input {} is inside it and would be lost when it is replaced; write the output elsewhere",
                    input.display()
                ),
            ));
        }
    }
    Ok(())
}

/// The folder `out` lives in, and its name.
fn parent_and_name(out: &Path) -> Result<(PathBuf, String), OutputError> {
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = match out.file_name() {
        Some(n) => n.to_string_lossy().into_owned(),
        None => {
            return Err(refused(
                out,
                "it names no folder (it ends in '..' or is a root)",
            ));
        }
    };
    Ok((parent, name))
}

/// The advisory lock on one output, held while it is staged and committed. Its file,
/// `.NAME.lock` in the parent, is removed when the lock is released.
#[derive(Debug)]
struct OutputLock {
    file: File,
    path: PathBuf,
}

impl OutputLock {
    fn acquire(out: &Path, parent: &Path, name: &str) -> Result<Self, OutputError> {
        let path = parent.join(format!(".{name}.lock"));
        // A lock file can be unlinked by its holder between our open and our lock: then we
        // hold a lock on a file nobody else will open. Lock, then check that the path still
        // names the file we locked; retry otherwise.
        for _ in 0..16 {
            let mut file = std::fs::OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(&path)
                .map_err(|source| OutputError::NotWritable {
                    path: out.to_path_buf(),
                    dir: parent.to_path_buf(),
                    source,
                })?;
            match file.try_lock() {
                Ok(()) => {}
                Err(std::fs::TryLockError::WouldBlock) => {
                    let holder = std::fs::read_to_string(&path)
                        .ok()
                        .map(|s| s.trim().to_string())
                        .filter(|s| !s.is_empty())
                        .unwrap_or_else(|| "unknown".into());
                    return Err(OutputError::Busy {
                        path: out.to_path_buf(),
                        holder,
                    });
                }
                Err(std::fs::TryLockError::Error(e)) => return Err(io_err(&path, e)),
            }
            if same_file(&file, &path) {
                file.set_len(0).map_err(|e| io_err(&path, e))?;
                write!(file, "{}", std::process::id()).map_err(|e| io_err(&path, e))?;
                return Ok(Self { file, path });
            }
        }
        Err(refused(out, format!("cannot lock {}", path.display())))
    }
}

#[cfg(unix)]
fn same_file(file: &File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (file.metadata(), std::fs::metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

#[cfg(not(unix))]
fn same_file(_file: &File, path: &Path) -> bool {
    path.exists()
}

impl Drop for OutputLock {
    fn drop(&mut self) {
        // Unlink while still holding the lock, so a waiting run retries on a fresh file.
        let _ = std::fs::remove_file(&self.path);
        let _ = self.file.unlock();
    }
}

/// Whether process `pid` is running (Linux: /proc; elsewhere assumed running, so a stale
/// folder of another process is left alone rather than risk removing a live one's).
fn process_alive(pid: u32) -> bool {
    if cfg!(target_os = "linux") {
        Path::new("/proc").join(pid.to_string()).exists()
    } else {
        true
    }
}

/// Removes the entries of `dir` that are `kind`'s (recursing into its sub-directories), then
/// `dir` itself if that left it empty. Returns whether `dir` is gone: entries that are not
/// ours are never removed.
fn remove_ours(dir: &Path, kind: &OutputKind) -> Result<bool, OutputError> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(true),
        Err(e) => return Err(io_err(dir, e)),
    };
    for entry in entries {
        let entry = entry.map_err(|e| io_err(dir, e))?;
        let Some(name) = entry.file_name().to_str().map(str::to_owned) else {
            continue;
        };
        let ty = entry.file_type().map_err(|e| io_err(&entry.path(), e))?;
        if ty.is_file() && (kind.owns_file(&name) || kind.owns_lock(&name)) {
            std::fs::remove_file(entry.path()).map_err(|e| io_err(&entry.path(), e))?;
        } else if ty.is_dir()
            && let Some(sub) = kind
                .sub_kind(&name)
                .or_else(|| kind.staging_kind(&name))
                .or_else(|| kind.numbered_dir_kind(&name))
        {
            remove_ours(&entry.path(), sub)?;
        }
    }
    match std::fs::remove_dir(dir) {
        Ok(()) => Ok(true),
        Err(e) if e.kind() == std::io::ErrorKind::DirectoryNotEmpty => Ok(false),
        Err(e) => Err(io_err(dir, e)),
    }
}

/// A staging or moved-aside folder of an earlier run into `name`: `.NAME.tmp-PID` or
/// `.NAME.old-PID`.
fn stale_pid(entry: &str, name: &str, tag: &str) -> Option<u32> {
    entry
        .strip_prefix(&format!(".{name}.{tag}-"))
        .and_then(|pid| pid.parse().ok())
}

/// Under the lock: removes the staging folders that runs into `out` left behind when they
/// were killed, and puts back an old output a two-rename commit had moved aside when the
/// destination is missing (the commit was cut between its renames).
fn sweep_stale(
    out: &Path,
    parent: &Path,
    name: &str,
    kind: &OutputKind,
) -> Result<(), OutputError> {
    let me = std::process::id();
    let mut tmps = Vec::new();
    let mut olds = Vec::new();
    for entry in std::fs::read_dir(parent).map_err(|e| io_err(parent, e))? {
        let entry = entry.map_err(|e| io_err(parent, e))?;
        let Some(file) = entry.file_name().to_str().map(str::to_owned) else {
            continue;
        };
        // We hold the lock, so a folder of our own pid is from an earlier, abandoned
        // StagedDir of this process; one of another live process is not ours to judge.
        let stale = |pid: u32| pid == me || !process_alive(pid);
        if stale_pid(&file, name, "tmp").is_some_and(stale) {
            tmps.push(entry.path());
        } else if let Some(pid) = stale_pid(&file, name, "old").filter(|&p| stale(p)) {
            olds.push((pid, entry.path()));
        }
    }
    if std::fs::symlink_metadata(out).is_err()
        && let Some(newest) = olds.iter().map(|(pid, _)| *pid).max()
        && let Some(at) = olds.iter().position(|(pid, _)| *pid == newest)
    {
        let (_, old) = olds.swap_remove(at);
        std::fs::rename(&old, out).map_err(|e| io_err(&old, e))?;
    }
    for dir in tmps.iter().chain(olds.iter().map(|(_, p)| p)) {
        remove_ours(dir, kind)?;
    }
    Ok(())
}

/// Where a simulated crash stops a commit ([`StagedDir::commit_interrupted_at`]).
#[doc(hidden)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CommitStep {
    /// After the re-check, before anything moved.
    BeforeSwap,
    /// After the swap (exchange) or the first rename (fallback).
    AfterFirstMove,
    /// After the new output is in place, before the old one was deleted.
    BeforeCleanup,
}

/// How the commit moves directories: an atomic exchange where the OS has one, or the
/// fallback of two renames (forced in tests of the fallback's recovery).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Swap {
    Exchange,
    TwoRenames,
}

/// A directory being written: files go under [`StagedDir::path`]; [`StagedDir::commit`] puts
/// it in place of `out`. Dropped without a commit, the staging directory is removed.
#[derive(Debug)]
pub struct StagedDir {
    out: PathBuf,
    tmp: PathBuf,
    old: PathBuf,
    force: bool,
    kind: &'static OutputKind,
    inputs: Vec<PathBuf>,
    committed: bool,
    _lock: OutputLock,
}

impl StagedDir {
    /// Checks `out` ([`check_replaceable`]), locks it against other runs, sweeps what killed
    /// runs left, and creates the staging directory (which also proves the parent writable).
    pub fn begin(
        out: &Path,
        force: bool,
        kind: &'static OutputKind,
        inputs: &[&Path],
    ) -> Result<Self, OutputError> {
        let (parent, name) = parent_and_name(out)?;
        if !parent.is_dir() {
            return Err(refused(
                out,
                format!("its parent {} is not a directory", parent.display()),
            ));
        }
        check_replaceable(out, force, kind, inputs)?;
        let lock = OutputLock::acquire(out, &parent, &name)?;
        sweep_stale(out, &parent, &name, kind)?;
        // The sweep may have put an old output back: check again.
        check_replaceable(out, force, kind, inputs)?;
        let pid = std::process::id();
        let tmp = parent.join(format!(".{name}.tmp-{pid}"));
        let old = parent.join(format!(".{name}.old-{pid}"));
        std::fs::create_dir(&tmp).map_err(|source| OutputError::NotWritable {
            path: out.to_path_buf(),
            dir: parent.to_path_buf(),
            source,
        })?;
        Ok(Self {
            out: out.to_path_buf(),
            tmp,
            old,
            force,
            kind,
            inputs: inputs.iter().map(|p| p.to_path_buf()).collect(),
            committed: false,
            _lock: lock,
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

    /// Puts the staged directory in place of `out`, after checking `out` again: it may have
    /// appeared, or been filled with files that are not ours, during the run. The old output
    /// (if any) is swapped out atomically and then deleted, entry by entry.
    pub fn commit(self) -> Result<PathBuf, OutputError> {
        self.commit_with(preferred_swap(), None)
    }

    /// The commit, stopped dead at `step` as if the process had been killed there (no
    /// cleanup runs, the lock is released as the OS releases a dead process's): for the
    /// fault-injection tests.
    #[doc(hidden)]
    pub fn commit_interrupted_at(self, step: CommitStep) -> Result<PathBuf, OutputError> {
        self.commit_with(preferred_swap(), Some(step))
    }

    #[doc(hidden)]
    pub fn commit_by_two_renames_interrupted_at(
        self,
        step: Option<CommitStep>,
    ) -> Result<PathBuf, OutputError> {
        self.commit_with(Swap::TwoRenames, step)
    }

    fn commit_with(
        mut self,
        swap: Swap,
        crash_at: Option<CommitStep>,
    ) -> Result<PathBuf, OutputError> {
        let crash = |step: CommitStep, this: &mut Self| {
            if crash_at == Some(step) {
                // A killed process runs no destructor: the staging folder stays.
                this.committed = true;
                true
            } else {
                false
            }
        };
        let inputs: Vec<&Path> = self.inputs.iter().map(PathBuf::as_path).collect();
        check_replaceable(&self.out, self.force, self.kind, &inputs)?;
        if crash(CommitStep::BeforeSwap, &mut self) {
            return Ok(self.out.clone());
        }
        let exists = std::fs::symlink_metadata(&self.out).is_ok();
        let old_at = if !exists {
            // Nothing to replace: a rename that fails if something appeared meanwhile.
            rename_noreplace(&self.tmp, &self.out).map_err(|e| {
                if e.kind() == std::io::ErrorKind::AlreadyExists {
                    refused(
                        &self.out,
                        "it was created by someone else during the run; nothing was replaced",
                    )
                } else {
                    io_err(&self.out, e)
                }
            })?;
            None
        } else if swap == Swap::Exchange && exchange(&self.tmp, &self.out).is_ok() {
            // The old output is now at the staging name; give it the name that says so.
            self.committed = true;
            if crash(CommitStep::AfterFirstMove, &mut self) {
                return Ok(self.out.clone());
            }
            std::fs::rename(&self.tmp, &self.old).map_err(|e| io_err(&self.tmp, e))?;
            Some(self.old.clone())
        } else {
            std::fs::rename(&self.out, &self.old).map_err(|e| io_err(&self.out, e))?;
            if crash(CommitStep::AfterFirstMove, &mut self) {
                return Ok(self.out.clone());
            }
            if let Err(e) = std::fs::rename(&self.tmp, &self.out) {
                let _ = std::fs::rename(&self.old, &self.out);
                return Err(io_err(&self.out, e));
            }
            Some(self.old.clone())
        };
        self.committed = true;
        if crash(CommitStep::BeforeCleanup, &mut self) {
            return Ok(self.out.clone());
        }
        if let Some(old) = old_at
            && !remove_ours(&old, self.kind)?
        {
            // Files that are not ours appeared in the old output after the check: they are
            // kept where they are, and the user is told.
            log::warn!(
                "files that mosaicnav did not write appeared in {} during the run; they were kept in {}",
                self.out.display(),
                old.display()
            );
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

fn preferred_swap() -> Swap {
    if cfg!(target_os = "linux") {
        Swap::Exchange
    } else {
        Swap::TwoRenames
    }
}

#[cfg(target_os = "linux")]
fn c_path(p: &Path) -> std::io::Result<std::ffi::CString> {
    use std::os::unix::ffi::OsStrExt;
    std::ffi::CString::new(p.as_os_str().as_bytes())
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::InvalidInput, "path holds a NUL byte"))
}

#[cfg(target_os = "linux")]
fn renameat2(from: &Path, to: &Path, flags: libc::c_uint) -> std::io::Result<()> {
    let (a, b) = (c_path(from)?, c_path(to)?);
    // SAFETY: both are valid NUL-terminated paths that outlive the call; AT_FDCWD resolves
    // them as std::fs::rename does.
    let r = unsafe {
        libc::renameat2(
            libc::AT_FDCWD,
            a.as_ptr(),
            libc::AT_FDCWD,
            b.as_ptr(),
            flags,
        )
    };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Swaps two existing paths atomically (Linux 3.15+, on file systems that support it).
#[cfg(target_os = "linux")]
fn exchange(a: &Path, b: &Path) -> std::io::Result<()> {
    renameat2(a, b, libc::RENAME_EXCHANGE)
}

#[cfg(not(target_os = "linux"))]
fn exchange(_a: &Path, _b: &Path) -> std::io::Result<()> {
    Err(std::io::Error::from(std::io::ErrorKind::Unsupported))
}

/// Renames `from` to `to`, failing with `AlreadyExists` if `to` exists. Where the OS cannot
/// say so atomically, a plain rename: it too fails on an existing non-empty directory, and
/// replacing an empty one loses nothing.
fn rename_noreplace(from: &Path, to: &Path) -> std::io::Result<()> {
    #[cfg(target_os = "linux")]
    match renameat2(from, to, libc::RENAME_NOREPLACE) {
        Err(e) if e.raw_os_error() == Some(libc::EEXIST) => {
            return Err(std::io::Error::from(std::io::ErrorKind::AlreadyExists));
        }
        Err(e) if matches!(e.raw_os_error(), Some(libc::EINVAL) | Some(libc::ENOSYS)) => {}
        other => return other,
    }
    std::fs::rename(from, to)
}

/// What an existing file must be for [`write_file`] to replace it: a file of the format we
/// would write there (a `.npy` grid, a PNG picture, our text formats).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FileKind {
    /// A `.npy` grid (its magic is checked).
    Npy,
    /// A PNG picture (its signature is checked).
    Png,
    /// A text file we write (TUM trajectory, CSV, JSON): replaced when it is valid UTF-8.
    Text,
}

impl FileKind {
    fn what(self) -> &'static str {
        match self {
            FileKind::Npy => "a .npy grid",
            FileKind::Png => "a PNG image",
            FileKind::Text => "a text file",
        }
    }

    fn matches(self, head: &[u8]) -> bool {
        match self {
            FileKind::Npy => head.starts_with(b"\x93NUMPY"),
            FileKind::Png => head.starts_with(b"\x89PNG\r\n\x1a\n"),
            // UTF-8 throughout, allowing a character cut by the end of the sample.
            FileKind::Text => match std::str::from_utf8(head) {
                Ok(_) => true,
                Err(e) => e.error_len().is_none(),
            },
        }
    }
}

/// Counter for unique temporary names within one process.
static TEMP_SERIAL: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// Writes `bytes` to `path` through a unique temporary file beside it (removed on failure),
/// renamed into place: a crash never leaves half a file, and no other file is touched. An
/// existing `path` is replaced only if it is a regular file of `kind` and none of `inputs`.
pub fn write_file(
    path: &Path,
    bytes: &[u8],
    kind: FileKind,
    inputs: &[&Path],
) -> Result<(), OutputError> {
    check_file_replaceable(path, kind, inputs)?;
    let (parent, name) = parent_and_name(path)?;
    let serial = TEMP_SERIAL.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let tmp = parent.join(format!(".{name}.tmp-{}-{serial}", std::process::id()));
    let written = (|| {
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(io_err(path, e));
    }
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io_err(path, e)
    })
}

/// [`write_file`]'s checks alone, for a command to run before any work.
pub fn check_file_replaceable(
    path: &Path,
    kind: FileKind,
    inputs: &[&Path],
) -> Result<(), OutputError> {
    let (parent, _) = parent_and_name(path)?;
    if !parent.is_dir() {
        return Err(refused(
            path,
            format!("its folder {} does not exist", parent.display()),
        ));
    }
    if let Some(out) = resolved(path) {
        for input in inputs {
            if resolved(input).is_some_and(|i| i == out) {
                return Err(refused(
                    path,
                    "it is one of this run's inputs; write the output elsewhere",
                ));
            }
        }
    }
    let meta = match std::fs::symlink_metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(io_err(path, e)),
    };
    if !meta.is_file() {
        return Err(refused(
            path,
            "it exists and is not a regular file (a folder, link or device is never replaced)",
        ));
    }
    let mut head = Vec::with_capacity(4096);
    {
        use std::io::Read;
        let f = File::open(path).map_err(|e| io_err(path, e))?;
        f.take(4096)
            .read_to_end(&mut head)
            .map_err(|e| io_err(path, e))?;
    }
    if !head.is_empty() && !kind.matches(&head) {
        return Err(refused(
            path,
            format!(
                "it exists and is not {}: mosaicnav replaces only a file of the kind it writes there",
                kind.what()
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    static TEST_KIND: OutputKind = OutputKind {
        what: "test output",
        markers: &[("index.json", &["version"])],
        files: &["index.json", "data.txt"],
        numbered: &[("frame_", ".png")],
        dirs: &[],
        numbered_dirs: None,
    };

    static NESTED_KIND: OutputKind = OutputKind {
        what: "nested output",
        markers: &[("top.json", &["seed"])],
        files: &["top.json"],
        numbered: &[],
        dirs: &[("inner", &TEST_KIND)],
        numbered_dirs: None,
    };

    struct Root(PathBuf);
    impl Root {
        fn new(tag: &str) -> Self {
            let p = std::env::temp_dir().join(format!(
                "mosaicnav-out-{tag}-{}-{}",
                std::process::id(),
                TEMP_SERIAL.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
            ));
            let _ = std::fs::remove_dir_all(&p);
            std::fs::create_dir_all(&p).unwrap();
            Self(p)
        }
        fn entries(&self) -> Vec<String> {
            let mut v: Vec<String> = std::fs::read_dir(&self.0)
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            v.sort();
            v
        }
    }
    impl Drop for Root {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn write_ours(dir: &Path, version: u32) {
        std::fs::create_dir_all(dir).unwrap();
        std::fs::write(
            dir.join("index.json"),
            format!("{{\"version\": {version}}}"),
        )
        .unwrap();
        std::fs::write(dir.join("data.txt"), format!("v{version}")).unwrap();
        std::fs::write(dir.join("frame_00001.png"), "png").unwrap();
    }

    fn version_of(dir: &Path) -> String {
        std::fs::read_to_string(dir.join("data.txt")).unwrap()
    }

    #[test]
    fn a_failed_write_leaves_the_old_directory_and_no_staging() {
        let root = Root::new("failed");
        let out = root.0.join("out");
        write_ours(&out, 1);
        // Not empty: refused without force.
        assert!(matches!(
            StagedDir::begin(&out, false, &TEST_KIND, &[]),
            Err(OutputError::Refused { .. })
        ));
        // Forced but dropped before the commit (an error midway): the old one stays.
        {
            let staged = StagedDir::begin(&out, true, &TEST_KIND, &[]).unwrap();
            write_ours(staged.path(), 2);
        }
        assert_eq!(version_of(&out), "v1");
        assert_eq!(root.entries(), ["out"], "staging or lock left behind");
        // Committed: replaced, and nothing else is left beside it.
        let staged = StagedDir::begin(&out, true, &TEST_KIND, &[]).unwrap();
        write_ours(staged.path(), 2);
        staged.commit().unwrap();
        assert_eq!(version_of(&out), "v2");
        assert_eq!(root.entries(), ["out"]);
    }

    #[test]
    fn force_refuses_a_folder_with_files_we_did_not_write_and_names_them() {
        let root = Root::new("foreign");
        let out = root.0.join("out");
        write_ours(&out, 1);
        std::fs::write(out.join("thesis.txt"), "draft").unwrap();
        std::fs::create_dir(out.join("user")).unwrap();
        let err = StagedDir::begin(&out, true, &TEST_KIND, &[]).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("thesis.txt") && msg.contains("user"), "{msg}");
        assert_eq!(
            std::fs::read_to_string(out.join("thesis.txt")).unwrap(),
            "draft"
        );
        assert_eq!(root.entries(), ["out"]);
    }

    #[test]
    fn force_refuses_a_folder_of_our_file_names_without_our_marker() {
        let root = Root::new("nomarker");
        let out = root.0.join("out");
        std::fs::create_dir_all(&out).unwrap();
        // Names we write, but the marker is not ours (a user's own index.json).
        std::fs::write(out.join("index.json"), "[1, 2, 3]").unwrap();
        std::fs::write(out.join("data.txt"), "mine").unwrap();
        let err = StagedDir::begin(&out, true, &TEST_KIND, &[]).unwrap_err();
        assert!(err.to_string().contains("index.json"), "{err}");
        assert_eq!(
            std::fs::read_to_string(out.join("data.txt")).unwrap(),
            "mine"
        );
    }

    #[test]
    fn force_never_replaces_a_folder_holding_the_runs_inputs() {
        let root = Root::new("inputs");
        let out = root.0.join("out");
        write_ours(&out, 1);
        // The input is a file we would otherwise own by name.
        let input = out.join("frame_00001.png");
        let err = StagedDir::begin(&out, true, &TEST_KIND, &[&input]).unwrap_err();
        assert!(err.to_string().contains("inside it"), "{err}");
        // Also through a relative path with '..' and for a folder input.
        let sneaky = out.join("../out/frame_00001.png");
        assert!(check_replaceable(&out, true, &TEST_KIND, &[&sneaky]).is_err());
        assert!(check_replaceable(&out, true, &TEST_KIND, &[&out]).is_err());
        assert!(input.exists());
    }

    #[test]
    fn nested_outputs_are_recognised_and_their_foreign_files_refused() {
        let root = Root::new("nested");
        let out = root.0.join("demo");
        std::fs::create_dir_all(&out).unwrap();
        write_ours(&out.join("inner"), 1);
        // No top marker, but an inner output of ours: recognised (an interrupted run).
        let nested_markers_ok = check_replaceable(&out, true, &NESTED_KIND, &[]);
        assert!(
            nested_markers_ok.is_err(),
            "no top marker: not provably ours"
        );
        std::fs::write(out.join("top.json"), "{\"seed\": 1}").unwrap();
        check_replaceable(&out, true, &NESTED_KIND, &[]).unwrap();
        std::fs::write(out.join("inner/notes.md"), "mine").unwrap();
        let err = check_replaceable(&out, true, &NESTED_KIND, &[]).unwrap_err();
        assert!(err.to_string().contains("notes.md"), "{err}");
    }

    #[test]
    fn a_second_run_into_the_same_output_is_refused_while_the_first_holds_it() {
        let root = Root::new("lock");
        let out = root.0.join("out");
        let first = StagedDir::begin(&out, false, &TEST_KIND, &[]).unwrap();
        let second = StagedDir::begin(&out, false, &TEST_KIND, &[]);
        assert!(
            matches!(second, Err(OutputError::Busy { .. })),
            "{second:?}"
        );
        write_ours(first.path(), 1);
        first.commit().unwrap();
        // Released: a forced run may now replace it.
        let third = StagedDir::begin(&out, true, &TEST_KIND, &[]).unwrap();
        write_ours(third.path(), 2);
        third.commit().unwrap();
        assert_eq!(version_of(&out), "v2");
        assert_eq!(root.entries(), ["out"]);
    }

    #[test]
    fn the_commit_rechecks_a_destination_that_appeared_during_the_run() {
        let root = Root::new("recheck");
        let out = root.0.join("out");
        let staged = StagedDir::begin(&out, false, &TEST_KIND, &[]).unwrap();
        write_ours(staged.path(), 1);
        // Someone makes the folder and puts a file in it while we work.
        std::fs::create_dir(&out).unwrap();
        std::fs::write(out.join("mine.txt"), "keep").unwrap();
        let err = staged.commit().unwrap_err();
        assert!(matches!(err, OutputError::Refused { .. }), "{err}");
        assert_eq!(
            std::fs::read_to_string(out.join("mine.txt")).unwrap(),
            "keep"
        );
        assert_eq!(root.entries(), ["out"], "the refused staging is removed");
    }

    /// Kills the commit at each step (as a SIGKILL would: no destructor runs) and checks
    /// that the destination is the complete old output or the complete new one, and that
    /// the next run leaves nothing behind.
    #[test]
    fn a_commit_killed_at_any_step_leaves_the_old_or_the_new_output_and_the_next_run_cleans_up() {
        for step in [
            CommitStep::BeforeSwap,
            CommitStep::AfterFirstMove,
            CommitStep::BeforeCleanup,
        ] {
            let root = Root::new("kill");
            let out = root.0.join("out");
            write_ours(&out, 1);
            let staged = StagedDir::begin(&out, true, &TEST_KIND, &[]).unwrap();
            write_ours(staged.path(), 2);
            staged.commit_interrupted_at(step).unwrap();
            let v = version_of(&out);
            assert!(v == "v1" || v == "v2", "{step:?}: {v}");
            // Complete: all three files there.
            assert!(out.join("index.json").is_file() && out.join("frame_00001.png").is_file());
            let expect = if step == CommitStep::BeforeSwap {
                "v1"
            } else {
                "v2"
            };
            assert_eq!(v, expect, "{step:?}");
            // The next run sweeps what was left and commits normally.
            let next = StagedDir::begin(&out, true, &TEST_KIND, &[]).unwrap();
            write_ours(next.path(), 3);
            next.commit().unwrap();
            assert_eq!(version_of(&out), "v3", "{step:?}");
            assert_eq!(root.entries(), ["out"], "{step:?}: leftovers");
        }
    }

    /// The two-rename fallback can be cut between its renames with the destination missing:
    /// the next run puts the old output back before doing anything else.
    #[test]
    fn a_two_rename_commit_cut_between_its_renames_is_rolled_back_by_the_next_run() {
        let root = Root::new("fallback");
        let out = root.0.join("out");
        write_ours(&out, 1);
        let staged = StagedDir::begin(&out, true, &TEST_KIND, &[]).unwrap();
        write_ours(staged.path(), 2);
        staged
            .commit_by_two_renames_interrupted_at(Some(CommitStep::AfterFirstMove))
            .unwrap();
        assert!(
            !out.exists(),
            "the fallback's window: the destination is missing"
        );
        // A run that does not even force: recovery comes first, then the usual refusal.
        let refused = StagedDir::begin(&out, false, &TEST_KIND, &[]);
        assert!(matches!(refused, Err(OutputError::Refused { .. })));
        assert_eq!(version_of(&out), "v1", "the old output is back");
        assert_eq!(root.entries(), ["out"]);
        // And the fallback completes normally when not cut.
        let staged = StagedDir::begin(&out, true, &TEST_KIND, &[]).unwrap();
        write_ours(staged.path(), 2);
        staged.commit_by_two_renames_interrupted_at(None).unwrap();
        assert_eq!(version_of(&out), "v2");
        assert_eq!(root.entries(), ["out"]);
    }

    #[test]
    fn stale_staging_of_a_live_other_process_is_left_alone() {
        let root = Root::new("live");
        let out = root.0.join("out");
        // pid 1 is always running.
        let live = root.0.join(".out.tmp-1");
        std::fs::create_dir(&live).unwrap();
        std::fs::write(live.join("data.txt"), "theirs").unwrap();
        let staged = StagedDir::begin(&out, false, &TEST_KIND, &[]).unwrap();
        drop(staged);
        assert!(live.join("data.txt").exists());
    }

    #[test]
    fn write_file_replaces_only_its_own_kind_and_never_an_input() {
        let root = Root::new("file");
        let npy = root.0.join("dt.npy");
        write_file(&npy, b"\x93NUMPY one", FileKind::Npy, &[]).unwrap();
        write_file(&npy, b"\x93NUMPY two", FileKind::Npy, &[]).unwrap();
        assert_eq!(std::fs::read(&npy).unwrap(), b"\x93NUMPY two");
        // A user's file of another kind at that name is kept.
        let thesis = root.0.join("thesis.npy");
        std::fs::write(&thesis, "my thesis").unwrap();
        assert!(write_file(&thesis, b"\x93NUMPY", FileKind::Npy, &[]).is_err());
        assert_eq!(std::fs::read_to_string(&thesis).unwrap(), "my thesis");
        // Text replaces text, however long (the 4 KiB sample here ends inside a character),
        // but not a binary file.
        let txt = root.0.join("notes.json");
        std::fs::write(&txt, format!("a{}", "é".repeat(3000))).unwrap();
        write_file(&txt, b"{}", FileKind::Text, &[]).unwrap();
        std::fs::write(&txt, [0xFFu8; 5000]).unwrap();
        assert!(write_file(&txt, b"{}", FileKind::Text, &[]).is_err());
        std::fs::remove_file(&txt).unwrap();
        // A user's `X.tmp` beside the output is never touched.
        let user_tmp = root.0.join("dt.npy.tmp");
        std::fs::write(&user_tmp, "user's").unwrap();
        write_file(&npy, b"\x93NUMPY three", FileKind::Npy, &[]).unwrap();
        assert_eq!(std::fs::read_to_string(&user_tmp).unwrap(), "user's");
        // The output may not be an input, even as a PNG over a PNG.
        let png = root.0.join("mask.png");
        std::fs::write(&png, b"\x89PNG\r\n\x1a\nrest").unwrap();
        let err = write_file(&png, b"\x89PNG\r\n\x1a\n", FileKind::Png, &[&png]).unwrap_err();
        assert!(err.to_string().contains("inputs"), "{err}");
        // A folder, or a missing parent: refused, nothing created.
        assert!(write_file(&root.0, b"x", FileKind::Text, &[]).is_err());
        assert!(write_file(&root.0.join("no/such.npy"), b"x", FileKind::Npy, &[]).is_err());
        let mut names = root.entries();
        names.sort();
        assert_eq!(names, ["dt.npy", "dt.npy.tmp", "mask.png", "thesis.npy"]);
    }

    #[test]
    fn numbered_names_need_digits_between_prefix_and_suffix() {
        assert!(TEST_KIND.owns_file("frame_00012.png"));
        assert!(!TEST_KIND.owns_file("frame_.png"));
        assert!(!TEST_KIND.owns_file("frame_12a.png"));
        assert!(!TEST_KIND.owns_file("frame_12.png.bak"));
        assert!(TEST_KIND.owns_file(".index.json.tmp-123-4"));
        assert!(!TEST_KIND.owns_file(".index.json.tmp-123"));
        assert!(!TEST_KIND.owns_file(".thesis.txt.tmp-1-2"));
    }
}
