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

/// Runs `write` on `path`'s exact name in a temporary sibling folder, then renames the
/// file into place. (The exact name: the nifti writer picks its format from the extension.)
pub fn write_atomically(path: &Path, write: impl FnOnce(&Path) -> Result<(), String>) -> Result<(), FileError> {
    let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
        return Err(error(path, "not a file name"));
    };
    let parent = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let folder = parent.join(format!(".brachyfit-partial-{}-{name}", std::process::id()));
    let tmp = folder.join(name);
    let result = std::fs::create_dir_all(&folder)
        .map_err(|e| e.to_string())
        .and_then(|_| write(&tmp))
        .and_then(|_| std::fs::rename(&tmp, path).map_err(|e| e.to_string()));
    let _ = std::fs::remove_dir_all(&folder);
    result.map_err(|p| error(path, format!("could not write: {p}")))
}
