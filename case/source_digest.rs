// Shared by the build scripts of brachyfit-case and brachyfit-coordinator (`include!`): a
// digest of the sources, the lock file and the compiler that decide a build's floating-point
// results. Two builds whose digests match compute the same bits from the same inputs; any
// change to those sources, comments included, counts as another build, since telling a
// harmless edit from one that reorders a sum is not something a build script can do.

use std::path::{Path, PathBuf};

/// FNV-1a: the digest only tells builds apart; nobody gains by forging one.
fn fold(hash: &mut u64, bytes: &[u8]) {
    for &b in bytes {
        *hash = (*hash ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3);
    }
}

fn files(dir: &Path, out: &mut Vec<PathBuf>) {
    let entries = std::fs::read_dir(dir).unwrap_or_else(|e| panic!("reading {}: {e}", dir.display()));
    for entry in entries {
        let path = entry.expect("a directory entry").path();
        if path.is_dir() {
            files(&path, out);
        } else if path.extension().is_some_and(|x| x == "rs") {
            out.push(path);
        }
    }
}

/// The digest of the Rust sources at or under `paths` (relative to the workspace root), the
/// workspace's `Cargo.lock`, the compiler's version and the target, as sixteen hex digits;
/// tells Cargo to run the build script again when any of them changes.
fn source_digest(sources: &[&str]) -> String {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("the workspace root").to_path_buf();
    let mut paths = Vec::new();
    for source in sources {
        let source = root.join(source);
        println!("cargo:rerun-if-changed={}", source.display());
        if source.is_dir() {
            files(&source, &mut paths);
        } else {
            paths.push(source);
        }
    }
    let lock = root.join("Cargo.lock");
    println!("cargo:rerun-if-changed={}", lock.display());
    paths.push(lock);
    paths.sort();
    let mut hash = 0xcbf2_9ce4_8422_2325u64;
    for path in &paths {
        let relative = path.strip_prefix(&root).expect("under the root").to_string_lossy().replace('\\', "/");
        let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
        fold(&mut hash, relative.as_bytes());
        fold(&mut hash, &(bytes.len() as u64).to_le_bytes());
        fold(&mut hash, &bytes);
    }
    let rustc = std::env::var("RUSTC").unwrap_or_else(|_| "rustc".into());
    let version = std::process::Command::new(&rustc).arg("-vV").output().expect("running rustc -vV").stdout;
    fold(&mut hash, &version);
    fold(&mut hash, std::env::var("TARGET").expect("Cargo sets TARGET").as_bytes());
    format!("{hash:016x}")
}
