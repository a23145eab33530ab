// Shared by the build scripts of brachyfit-case and brachyfit-coordinator (`include!`), and
// by a test of brachyfit-case: a digest of the sources, the lock file and the compiler that
// decide a build's floating-point results. Two builds whose digests match compute the same
// bits from the same inputs. A source counts by its tokens, so an edit of its comments, doc
// comments or layout is the same build, and a stopped study resumes after it; any change to
// the tokens counts as another build, since telling a harmless one from one that reorders a
// sum is not something a build script can do.

use std::path::{Path, PathBuf};
use std::str::FromStr;

use proc_macro2::{Delimiter, Spacing, TokenStream, TokenTree};

/// FNV-1a: the digest only tells builds apart; nobody gains by forging one.
fn fold(hash: &mut u64, bytes: &[u8]) {
    for &b in bytes {
        *hash = (*hash ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3);
    }
}

/// Folds a token stream in: each token's kind and text, a punctuation's spacing (which tells
/// `&&` from `& &`) and a group's delimiter, leaving out doc attributes (`///` and `//!`
/// comments, which the lexer turns into `#[doc = ".."]`).
fn fold_tokens(hash: &mut u64, tokens: TokenStream) {
    let tokens: Vec<TokenTree> = tokens.into_iter().collect();
    let mut i = 0;
    while i < tokens.len() {
        if is_doc_attribute(&tokens[i..]) {
            i += if matches!(&tokens[i + 1], TokenTree::Punct(p) if p.as_char() == '!') { 3 } else { 2 };
            continue;
        }
        match &tokens[i] {
            TokenTree::Group(g) => {
                let open = match g.delimiter() {
                    Delimiter::Parenthesis => b"(",
                    Delimiter::Brace => b"{",
                    Delimiter::Bracket => b"[",
                    Delimiter::None => b"0",
                };
                fold(hash, open);
                fold_tokens(hash, g.stream());
                fold(hash, b")");
            }
            TokenTree::Ident(ident) => {
                fold(hash, b"i");
                fold(hash, ident.to_string().as_bytes());
            }
            TokenTree::Punct(p) => {
                fold(hash, if p.spacing() == Spacing::Joint { b"j" } else { b"p" });
                fold(hash, p.as_char().to_string().as_bytes());
            }
            TokenTree::Literal(l) => {
                fold(hash, b"l");
                fold(hash, l.to_string().as_bytes());
            }
        }
        fold(hash, b" ");
        i += 1;
    }
}

/// `#[doc = ..]` or `#![doc = ..]` at the start of `tokens`.
fn is_doc_attribute(tokens: &[TokenTree]) -> bool {
    let TokenTree::Punct(hash) = &tokens[0] else { return false };
    if hash.as_char() != '#' {
        return false;
    }
    let bang = matches!(tokens.get(1), Some(TokenTree::Punct(p)) if p.as_char() == '!');
    let Some(TokenTree::Group(g)) = tokens.get(if bang { 2 } else { 1 }) else { return false };
    g.delimiter() == Delimiter::Bracket
        && matches!(g.stream().into_iter().next(), Some(TokenTree::Ident(i)) if i == "doc")
}

/// The digest of one file: a Rust source by its tokens (`fold_tokens`), anything else by
/// its bytes.
fn file_digest(path: &Path, bytes: &[u8]) -> u64 {
    let mut hash = 0xcbf2_9ce4_8422_2325u64;
    let source = path.extension().is_some_and(|x| x == "rs").then(|| std::str::from_utf8(bytes).ok()).flatten();
    match source.map(TokenStream::from_str) {
        Some(Ok(tokens)) => fold_tokens(&mut hash, tokens),
        Some(Err(e)) => panic!("{} does not lex as Rust: {e}", path.display()),
        None => fold(&mut hash, bytes),
    }
    hash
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
        fold(&mut hash, &file_digest(path, &bytes).to_le_bytes());
    }
    let rustc = std::env::var("RUSTC").unwrap_or_else(|_| "rustc".into());
    let version = std::process::Command::new(&rustc).arg("-vV").output().expect("running rustc -vV").stdout;
    fold(&mut hash, &version);
    fold(&mut hash, std::env::var("TARGET").expect("Cargo sets TARGET").as_bytes());
    format!("{hash:016x}")
}
