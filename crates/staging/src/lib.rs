//! All-or-nothing outputs for commands that write files.
//!
//! # Example
//!
//! ```
//! let dir = std::env::temp_dir().join(format!("staging-doc-{}", std::process::id()));
//! let staged = staging::Staged::new();
//! staged.create_dir_all(&dir.join("pred"))?;
//! staged.write(&dir.join("pred/0000.npy"), b"volume")?;
//! staged.write(&dir.join("metrics.json"), b"{}")?;
//! assert!(!dir.join("metrics.json").exists()); // nothing is visible before the commit
//! staged.commit().map_err(|(path, e)| std::io::Error::new(e.kind(), format!("{}: {e}", path.display())))?;
//! assert_eq!(std::fs::read(dir.join("pred/0000.npy"))?, b"volume");
//! # std::fs::remove_dir_all(&dir)?;
//! # Ok::<(), std::io::Error>(())
//! ```
//!
//! - [`write_atomic`]: one file, through a temporary sibling and a rename, so the path holds
//!   either its old content or the complete new one.
//! - [`Staged`]: many files that land together. [`Staged::write`] puts each under a hidden
//!   temporary sibling name (`.NAME.PID.partial`); [`Staged::commit`] renames them all into
//!   place in the order they were written; a `Staged` dropped without commit (an error, a
//!   panic) removes its temporaries and the folders it created, so a failed command leaves the
//!   tree as it found it. Files it would replace keep their old content until the commit.
//!
//! A process killed outright (`kill -9`, power loss) may leave `.partial` files behind, never
//! a torn file under a real name.

use std::collections::HashSet;
use std::ffi::OsString;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

/// The folder holding `path` (`.` for a bare file name) and the file name.
fn split(path: &Path) -> std::io::Result<(&Path, &std::ffi::OsStr)> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let name = path.file_name().ok_or_else(|| {
        std::io::Error::new(std::io::ErrorKind::InvalidInput, "path has no file name")
    })?;
    Ok((dir, name))
}

/// The hidden sibling `dir/.NAME.PID.SUFFIX` that stands in for `path` until it is renamed.
fn sibling(path: &Path, suffix: &str) -> std::io::Result<PathBuf> {
    let (dir, name) = split(path)?;
    let mut tmp = OsString::from(".");
    tmp.push(name);
    tmp.push(format!(".{}.{suffix}", std::process::id()));
    Ok(dir.join(tmp))
}

/// Creates `path` with `bytes` and flushes it to the disk.
fn write_synced(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut file = std::fs::File::create(path)?;
    file.write_all(bytes)?;
    file.sync_all()
}

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename, so that
/// `path` is either the old file or the complete new one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = sibling(path, "tmp")?;
    let result = write_synced(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, path));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// The staged files (temporary, final) in write order, the set of their temporary names, and
/// the folders created, outermost first.
#[derive(Default)]
struct Journal {
    files: Vec<(PathBuf, PathBuf)>,
    staged: HashSet<PathBuf>,
    folders: Vec<PathBuf>,
}

/// A set of files written together: nothing appears under a final name before
/// [`commit`](Self::commit), and a drop without commit removes everything staged. `Sync`, so
/// worker threads may write through a shared reference.
#[derive(Default)]
pub struct Staged {
    journal: Mutex<Journal>,
}

impl Staged {
    /// An empty set.
    pub fn new() -> Self {
        Self::default()
    }

    fn journal(&self) -> MutexGuard<'_, Journal> {
        self.journal.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Creates `dir` and its missing parents, remembering the ones it created so that a
    /// rollback removes them again (when empty).
    pub fn create_dir_all(&self, dir: &Path) -> std::io::Result<()> {
        let missing: Vec<PathBuf> = dir
            .ancestors()
            .filter(|a| !a.as_os_str().is_empty())
            .take_while(|a| std::fs::symlink_metadata(a).is_err())
            .map(Path::to_path_buf)
            .collect();
        std::fs::create_dir_all(dir)?;
        self.journal().folders.extend(missing.into_iter().rev());
        Ok(())
    }

    /// Stages `bytes` for `path` (creating its folder): written and flushed under the hidden
    /// name now, renamed to `path` by the commit. Staging one path twice keeps the later bytes.
    /// A `path` that is a folder is refused here, before anything lands.
    pub fn write(&self, path: &Path, bytes: &[u8]) -> std::io::Result<()> {
        if path.is_dir() {
            return Err(std::io::Error::new(
                std::io::ErrorKind::IsADirectory,
                "is a folder, not a file",
            ));
        }
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            self.create_dir_all(dir)?;
        }
        let tmp = sibling(path, "partial")?;
        // The write and its flush run outside the lock, so worker threads stage in parallel.
        if let Err(e) = write_synced(&tmp, bytes) {
            let _ = std::fs::remove_file(&tmp);
            let mut journal = self.journal();
            if journal.staged.remove(&tmp) {
                journal.files.retain(|(t, _)| *t != tmp);
            }
            return Err(e);
        }
        let mut journal = self.journal();
        if journal.staged.insert(tmp.clone()) {
            journal.files.push((tmp, path.to_path_buf()));
        }
        Ok(())
    }

    /// The number of files staged.
    pub fn len(&self) -> usize {
        self.journal().files.len()
    }

    /// Whether nothing is staged.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Renames every staged file to its final name, in write order. A rename refused here
    /// (the file system failing between staging and commit) stops the commit: the files not
    /// yet renamed are removed, the ones before stay, and the error names the final path.
    pub fn commit(self) -> Result<(), (PathBuf, std::io::Error)> {
        let mut journal = std::mem::take(&mut *self.journal());
        let files = std::mem::take(&mut journal.files);
        for (i, (tmp, path)) in files.iter().enumerate() {
            if let Err(e) = std::fs::rename(tmp, path) {
                for (rest, _) in &files[i..] {
                    let _ = std::fs::remove_file(rest);
                }
                return Err((path.clone(), e));
            }
        }
        Ok(())
    }
}

impl Drop for Staged {
    /// The rollback: removes the staged temporaries, then the folders this set created, the
    /// innermost first, each only if empty.
    fn drop(&mut self) {
        let journal = std::mem::take(&mut *self.journal());
        for (tmp, _) in &journal.files {
            let _ = std::fs::remove_file(tmp);
        }
        for dir in journal.folders.iter().rev() {
            let _ = std::fs::remove_dir(dir);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fresh folder under the system's temporary folder.
    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("staging-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// `files` (path under `dir`, bytes) staged in order.
    fn staged_files(dir: &Path, files: &[(&str, &[u8])]) -> Staged {
        let staged = Staged::new();
        for (path, bytes) in files {
            staged.write(&dir.join(path), bytes).unwrap();
        }
        staged
    }

    /// Every path under `dir`, relative, sorted.
    fn listing(dir: &Path) -> Vec<String> {
        fn walk(root: &Path, dir: &Path, out: &mut Vec<String>) {
            for entry in std::fs::read_dir(dir).unwrap() {
                let path = entry.unwrap().path();
                out.push(path.strip_prefix(root).unwrap().display().to_string());
                if path.is_dir() {
                    walk(root, &path, out);
                }
            }
        }
        let mut out = Vec::new();
        walk(dir, dir, &mut out);
        out.sort();
        out
    }

    #[test]
    fn nothing_appears_before_the_commit_and_everything_after() {
        let dir = scratch("commit");
        std::fs::write(dir.join("old.txt"), b"old").unwrap();
        let staged = staged_files(
            &dir,
            &[
                ("a/b/one.npy", b"1"),
                ("old.txt", b"new"),
                ("a/two.png", b"2"),
            ],
        );
        assert!(!dir.join("a/b/one.npy").exists());
        assert_eq!(std::fs::read(dir.join("old.txt")).unwrap(), b"old");
        assert_eq!(staged.len(), 3);
        staged.commit().unwrap();
        assert_eq!(
            listing(&dir),
            ["a", "a/b", "a/b/one.npy", "a/two.png", "old.txt"]
        );
        assert_eq!(std::fs::read(dir.join("old.txt")).unwrap(), b"new");
        assert_eq!(std::fs::read(dir.join("a/two.png")).unwrap(), b"2");
    }

    #[test]
    fn a_drop_without_commit_leaves_the_tree_as_it_was() {
        let dir = scratch("rollback");
        std::fs::create_dir_all(dir.join("kept")).unwrap();
        std::fs::write(dir.join("kept/x.txt"), b"x").unwrap();
        let before = listing(&dir);
        {
            let staged = Staged::new();
            staged.write(&dir.join("kept/x.txt"), b"changed").unwrap();
            staged.write(&dir.join("kept/new.txt"), b"n").unwrap();
            staged.write(&dir.join("made/deep/y.txt"), b"y").unwrap();
            staged.create_dir_all(&dir.join("empty/folder")).unwrap();
        }
        assert_eq!(listing(&dir), before);
        assert_eq!(std::fs::read(dir.join("kept/x.txt")).unwrap(), b"x");
    }

    #[test]
    fn a_rollback_keeps_a_created_folder_that_something_else_filled() {
        let dir = scratch("foreign");
        {
            let staged = Staged::new();
            staged.write(&dir.join("made/y.txt"), b"y").unwrap();
            std::fs::write(dir.join("made/other.txt"), b"o").unwrap();
        }
        assert_eq!(listing(&dir), ["made", "made/other.txt"]);
    }

    #[test]
    fn staging_a_path_twice_commits_the_later_bytes_once() {
        let dir = scratch("twice");
        let staged = staged_files(&dir, &[("f", b"first"), ("f", b"second")]);
        assert_eq!(staged.len(), 1);
        staged.commit().unwrap();
        assert_eq!(std::fs::read(dir.join("f")).unwrap(), b"second");
        assert_eq!(listing(&dir), ["f"]);
    }

    #[test]
    fn a_folder_in_the_way_is_refused_when_staged_and_the_rollback_clears_the_rest() {
        let dir = scratch("fail");
        std::fs::create_dir_all(dir.join("x.png")).unwrap();
        {
            let staged = Staged::new();
            staged.write(&dir.join("a.npy"), b"a").unwrap();
            let e = staged.write(&dir.join("x.png"), b"p").unwrap_err();
            assert_eq!(e.kind(), std::io::ErrorKind::IsADirectory);
            assert_eq!(staged.len(), 1);
        }
        assert_eq!(listing(&dir), ["x.png"]);
    }

    #[test]
    fn a_commit_that_cannot_rename_removes_what_is_left_and_names_the_path() {
        let dir = scratch("commit-fail");
        let staged = staged_files(&dir, &[("a.npy", b"a"), ("x.png", b"p"), ("z.npy", b"z")]);
        // The file system changes between staging and commit: a folder takes the name.
        std::fs::create_dir_all(dir.join("x.png/inside")).unwrap();
        let (path, _) = staged.commit().unwrap_err();
        assert_eq!(path, dir.join("x.png"));
        assert_eq!(listing(&dir), ["a.npy", "x.png", "x.png/inside"]);
    }

    #[test]
    fn an_atomic_write_replaces_the_whole_file_and_leaves_no_temporary() {
        let dir = scratch("atomic");
        write_atomic(&dir.join("f"), b"one").unwrap();
        write_atomic(&dir.join("f"), b"two").unwrap();
        assert_eq!(std::fs::read(dir.join("f")).unwrap(), b"two");
        assert_eq!(listing(&dir), ["f"]);
        assert!(write_atomic(&dir.join("missing/f"), b"x").is_err());
        assert_eq!(listing(&dir), ["f"]);
    }
}
