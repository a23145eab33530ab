//! How a client reaches a coordinator: its address and CA file checked before any connection.
//!
//! Workers and the operator's commands (`brachyfit status`, `study submit`, `health`) both
//! dial a coordinator. A mistake in the address or the CA file would otherwise surface only
//! as a failed connection: a worker retries that as an unreachable coordinator for its
//! `--give-up-after`, and a command prints a transport error that names neither flag. So
//! both check here first, with one set of messages naming the flag at fault.

use std::time::Duration;

use tonic::transport::{Certificate, ClientTlsConfig, Endpoint};

/// A mistake in `--coordinator` or `--ca-file`, worded for the person who typed it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mistake(String);

impl std::fmt::Display for Mistake {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Mistake {}

/// The CA certificate file's bytes (PEM), for `endpoint`; read once by a worker, which
/// reconnects with them.
pub fn read_ca_file(path: &std::path::Path) -> Result<Vec<u8>, Mistake> {
    std::fs::read(path).map_err(|e| Mistake(format!("--ca-file: reading {}: {e}", path.display())))
}

/// The endpoint for `address`, verified by the CA certificate `ca` (PEM) if given: an
/// `https://` address needs one and an `http://` address takes none.
pub fn endpoint(address: &str, ca: Option<&[u8]>) -> Result<Endpoint, Mistake> {
    let mistake = |what: String| Err(Mistake(what));
    let scheme = address.split_once("://").map(|(scheme, _)| scheme.to_ascii_lowercase());
    let tls = match scheme.as_deref() {
        Some("http") => false,
        Some("https") => true,
        _ => return mistake(format!("--coordinator {address}: the address needs its scheme, http:// or https://")),
    };
    if tls && ca.is_none() {
        return mistake(format!(
            "--coordinator {address}: an https:// address needs --ca-file, the CA certificate to verify it by"
        ));
    }
    if !tls && ca.is_some() {
        return mistake(format!("--coordinator {address}: --ca-file is given, so the address should be https://"));
    }
    let endpoint = Endpoint::from_shared(address.to_string())
        .map_err(|e| Mistake(format!("--coordinator {address}: not an address ({e})")))?
        .connect_timeout(Duration::from_secs(5))
        .tcp_nodelay(true)
        // A connection cut without a reset (a network partition, a NAT or firewall that
        // forgets it, the coordinator's host gone) would leave every call hanging on it
        // for good: HTTP/2 pings find it dead within 20 s.
        .http2_keep_alive_interval(Duration::from_secs(10))
        .keep_alive_timeout(Duration::from_secs(10))
        .keep_alive_while_idle(true);
    let Some(pem) = ca else { return Ok(endpoint) };
    // tonic takes a file without certificates as an empty set of roots, which fails only
    // at the handshake, as a coordinator that cannot be verified.
    use rustls_pki_types::{CertificateDer, pem::PemObject};
    let mut certificates = CertificateDer::pem_slice_iter(pem);
    match certificates.next() {
        Some(Ok(_)) if certificates.all(|c| c.is_ok()) => {}
        Some(Ok(_)) | Some(Err(_)) => return mistake("--ca-file: a certificate in it is not valid PEM".into()),
        None => return mistake("--ca-file: holds no PEM certificate (-----BEGIN CERTIFICATE-----)".into()),
    }
    endpoint
        .tls_config(ClientTlsConfig::new().ca_certificate(Certificate::from_pem(pem)))
        .map_err(|e| Mistake(format!("--ca-file: not a usable CA certificate ({e})")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_mistake_is_named_by_its_flag() {
        let bad_pem = b"-----BEGIN CERTIFICATE-----\n!!\n-----END CERTIFICATE-----\n";
        for (address, ca, want) in [
            ("head-node:7070", None, "needs its scheme, http:// or https://"),
            ("https://head-node:7070", None, "needs --ca-file"),
            ("http://head-node:7070", Some(&b"pem"[..]), "should be https://"),
            ("https://head-node:7070", Some(&b"not a certificate"[..]), "--ca-file: holds no PEM certificate"),
            ("https://head-node:7070", Some(&bad_pem[..]), "--ca-file: a certificate in it is not valid PEM"),
            ("http://head node:7070", None, "not an address"),
        ] {
            let error = endpoint(address, ca).unwrap_err().to_string();
            assert!(error.contains(want), "{address}: {error}");
        }
        assert!(endpoint("http://127.0.0.1:7070", None).is_ok());
        assert!(endpoint("HTTP://head-node:7070", None).is_ok(), "a scheme's case does not matter");
    }
}
