//! A fresh folder per unit test for the files it writes (stores, tokens): named by test and
//! process, so that tests running at once, or a crate's test run after an earlier one that
//! died, never see one another's files.

use std::path::PathBuf;

/// An empty folder under the system's temporary one, emptied first if an earlier run left it.
pub fn dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("brachyfit-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
