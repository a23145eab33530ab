//! What every reader and writer of a case's files shares: one error that names the file
//! and what is wrong with it, and writing under a temporary name renamed into place, so a
//! failed write leaves nothing behind.

use std::path::{Path, PathBuf};

/// A file that could not be read or written: the file and the problem.
#[derive(Debug, thiserror::Error)]
#[error("{}: {problem}", path.display())]
pub struct FileError {
    pub path: PathBuf,
    pub problem: String,
}

pub fn error(path: &Path, problem: impl Into<String>) -> FileError {
    FileError { path: path.to_owned(), problem: problem.into() }
}

/// A temporary folder removed when dropped unless kept, so that a writer that panics (a
/// bug, not an input) leaves nothing behind either.
struct Partial(Option<PathBuf>);

impl Partial {
    fn keep(mut self) {
        self.0 = None;
    }
}

impl Drop for Partial {
    fn drop(&mut self) {
        if let Some(folder) = &self.0 {
            let _ = std::fs::remove_dir_all(folder);
        }
    }
}

/// Runs `write` on `path`'s exact name in a temporary sibling folder, then renames the
/// file into place. (The exact name: the nifti writer picks its format from the extension.)
pub fn write_atomically(path: &Path, write: impl FnOnce(&Path) -> Result<(), String>) -> Result<(), FileError> {
    let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
        return Err(error(path, "not a file name"));
    };
    let parent = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let folder = parent.join(format!(".brachyfit-partial-{}-{name}", std::process::id()));
    let tmp = folder.join(name);
    let _partial = Partial(Some(folder.clone()));
    let result = std::fs::create_dir_all(&folder)
        .map_err(|e| e.to_string())
        .and_then(|_| write(&tmp))
        .and_then(|_| std::fs::rename(&tmp, path).map_err(|e| e.to_string()));
    result.map_err(|p| error(path, format!("could not write: {p}")))
}

/// Runs `write` on a temporary sibling folder of `path`, then renames the folder into
/// place: a folder of files that appears whole or not at all. `path` must not exist.
pub fn write_folder_atomically<E: From<FileError>>(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), E>,
) -> Result<(), E> {
    let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
        return Err(error(path, "not a folder name").into());
    };
    if path.exists() {
        return Err(error(path, "already exists; choose a new folder").into());
    }
    let parent = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let tmp = parent.join(format!(".brachyfit-partial-{}-{name}", std::process::id()));
    let partial = Partial(Some(tmp.clone()));
    let result = std::fs::create_dir_all(&tmp)
        .map_err(|e| E::from(error(&tmp, e.to_string())))
        .and_then(|_| write(&tmp))
        .and_then(|_| {
            std::fs::rename(&tmp, path).map_err(|e| E::from(error(path, format!("could not move into place: {e}"))))
        });
    if result.is_ok() {
        partial.keep();
    }
    result
}

#[cfg(test)]
mod folder_tests {
    use super::*;

    #[test]
    fn a_folder_appears_whole_or_not_at_all() {
        let base = std::env::temp_dir().join(format!("brachyfit-folder-{}", std::process::id()));
        std::fs::create_dir_all(&base).unwrap();
        let out = base.join("case");
        let failed = write_folder_atomically(&out, |tmp: &Path| -> Result<(), FileError> {
            std::fs::write(tmp.join("one"), "1").unwrap();
            Err(error(&tmp.join("two"), "disk full"))
        });
        assert!(failed.unwrap_err().to_string().contains("disk full"));
        assert_eq!(std::fs::read_dir(&base).unwrap().count(), 0, "nothing left behind");
        let panicked = std::panic::catch_unwind(|| {
            let _ = write_folder_atomically(&out, |tmp: &Path| -> Result<(), FileError> {
                std::fs::write(tmp.join("one"), "1").unwrap();
                panic!("a bug in a writer");
            });
        });
        assert!(panicked.is_err());
        assert_eq!(std::fs::read_dir(&base).unwrap().count(), 0, "nothing left behind by a panic");
        let panicked = std::panic::catch_unwind(|| {
            let _ = write_atomically(&base.join("file"), |tmp: &Path| {
                std::fs::write(tmp, "1").unwrap();
                panic!("a bug in a writer");
            });
        });
        assert!(panicked.is_err());
        assert_eq!(std::fs::read_dir(&base).unwrap().count(), 0, "nor by a file's writer");
        write_folder_atomically(&out, |tmp: &Path| -> Result<(), FileError> {
            std::fs::write(tmp.join("one"), "1").map_err(|e| error(tmp, e.to_string()))
        })
        .unwrap();
        assert_eq!(std::fs::read_to_string(out.join("one")).unwrap(), "1");
        let again = write_folder_atomically(&out, |_: &Path| -> Result<(), FileError> { Ok(()) });
        assert!(again.unwrap_err().to_string().contains("already exists"));
        std::fs::remove_dir_all(&base).unwrap();
    }
}
