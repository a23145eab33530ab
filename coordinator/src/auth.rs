//! The bearer token every RPC must carry. Created at random on first start (file mode
//! 0600) and compared in constant time, so a timing side channel tells an attacker nothing.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result, bail};
use tonic::{Request, Status};

#[derive(Clone)]
pub struct Token(String);

impl Token {
    /// Reads the token at `path`, creating a fresh random one if the file does not exist.
    pub fn load_or_create(path: &Path) -> Result<Self> {
        if path.exists() {
            return Self::read(path);
        }
        use rand::Rng;
        let mut rng = rand::rng();
        let token: String = (0..64).map(|_| format!("{:x}", rng.random_range(0..16u8))).collect();
        let mut options = std::fs::OpenOptions::new();
        options.write(true).create_new(true);
        #[cfg(unix)]
        {
            use std::os::unix::fs::OpenOptionsExt;
            options.mode(0o600);
        }
        let mut file = options.open(path).with_context(|| format!("creating token file {}", path.display()))?;
        writeln!(file, "{token}").with_context(|| format!("writing token file {}", path.display()))?;
        Ok(Self(token))
    }

    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading token file {}", path.display()))?;
        let token = text.trim().to_string();
        if token.len() < 16 {
            bail!("token file {}: a token must have at least 16 characters", path.display());
        }
        // It travels in an HTTP header, which takes visible ASCII only.
        if let Some(c) = token.chars().find(|c| !c.is_ascii_graphic()) {
            bail!("token file {}: a token is visible ASCII without spaces, this one holds {c:?}", path.display());
        }
        Ok(Self(token))
    }

    pub fn header(&self) -> String {
        format!("Bearer {}", self.0)
    }

    pub fn interceptor(&self) -> impl Fn(Request<()>) -> Result<Request<()>, Status> + Clone + use<> {
        let expected = self.header().into_bytes();
        move |request: Request<()>| {
            let given = request.metadata().get("authorization").map(|v| v.as_bytes()).unwrap_or(&[]);
            if constant_time_eq(given, &expected) {
                Ok(request)
            } else {
                Err(Status::unauthenticated("missing or wrong bearer token"))
            }
        }
    }

    /// Attaches the token to outgoing requests.
    pub fn attach(&self) -> impl Fn(Request<()>) -> Result<Request<()>, Status> + Clone + use<> {
        let value: tonic::metadata::MetadataValue<_> =
            self.header().parse().expect("a token is visible ASCII (`read`), which is valid metadata");
        move |mut request: Request<()>| {
            request.metadata_mut().insert("authorization", value.clone());
            Ok(request)
        }
    }
}

/// Equal length and equal bytes, with time depending only on the lengths.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_created_private_and_compared_exactly() {
        let dir = crate::scratch::dir("token");
        let path = dir.join("token");
        let t = Token::load_or_create(&path).unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            assert_eq!(std::fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o600);
        }
        assert_eq!(Token::load_or_create(&path).unwrap().0, t.0, "an existing token is kept");
        let check = t.interceptor();
        let mut ok = Request::new(());
        ok.metadata_mut().insert("authorization", t.header().parse().unwrap());
        assert!(check(ok).is_ok());
        let mut bad = Request::new(());
        bad.metadata_mut().insert("authorization", "Bearer nope".parse().unwrap());
        assert_eq!(check(bad).unwrap_err().code(), tonic::Code::Unauthenticated);
        assert!(check(Request::new(())).is_err());
        assert!(
            constant_time_eq(b"abc", b"abc") && !constant_time_eq(b"abc", b"abd") && !constant_time_eq(b"ab", b"abc")
        );
        // A file saved by an editor with a byte-order mark, or a PEM file given by mistake,
        // is refused by name instead of failing later as an HTTP header.
        let bad = dir.join("bad");
        for (text, what) in
            [("\u{feff}0123456789abcdef0123", "'\\u{feff}'"), ("-----BEGIN CERTIFICATE-----\nMIIB\n", "' '")]
        {
            std::fs::write(&bad, text).unwrap();
            let e = Token::read(&bad).err().expect("refused").to_string();
            assert!(e.contains("token file") && e.contains(what), "{e}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
