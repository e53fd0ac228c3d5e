//! `cdpr certs`: a lab CA and one certificate per role (docs/PROTOCOL.md, "Security").
//!
//! Each certificate's common name is its role (`sim`, `coordinator`, `base-1` .. `base-4`,
//! `perception`, `observer`, `router`: `cdpr_net::security::ROLES`), which the access control reads; it is
//! valid for server and client authentication (a peer both listens and connects) and names the
//! addresses it is reached at (a Zenoh peer checks the name on connect). Generated with rcgen,
//! the crate Zenoh itself uses.

use std::net::IpAddr;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use cdpr_net::TlsFiles;
use cdpr_net::security::ROLES;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose, SanType,
};

/// A scratch directory for a run's own certificates (`--secure` without `--certs`, the bench's
/// secure runs), removed when dropped, also on an error.
pub struct Scratch(PathBuf);

impl Scratch {
    /// A fresh path under the temporary directory (not created: [`write`] makes it).
    pub fn new() -> Result<Self> {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)?
            .subsec_nanos();
        Ok(Self(std::env::temp_dir().join(format!(
            "cdpr-certs-{}-{nanos}",
            std::process::id()
        ))))
    }

    /// Where the certificates go.
    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The files of `role` in a directory `cdpr certs` wrote.
pub fn files(dir: &Path, role: &str) -> TlsFiles {
    let s = |p: PathBuf| p.to_string_lossy().into_owned();
    TlsFiles {
        root_ca: s(dir.join("ca.pem")),
        cert: s(dir.join(format!("{role}.pem"))),
        key: s(dir.join(format!("{role}.key"))),
    }
}

/// The environment that gives a launched process the files of `role`.
pub fn env(dir: &Path, role: &str) -> [(&'static str, String); 3] {
    let f = files(dir, role);
    [
        ("CDPR_TLS_ROOT_CA", f.root_ca),
        ("CDPR_TLS_CERT", f.cert),
        ("CDPR_TLS_KEY", f.key),
    ]
}

/// Writes `ca.pem`, `ca.key` and `ROLE.pem`, `ROLE.key` for every role into `dir`, each
/// certificate naming `localhost` and the addresses `ips`. Private keys are readable by their
/// owner only.
pub fn write(dir: &Path, ips: &[IpAddr]) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut ca = CertificateParams::new(Vec::<String>::new())?;
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca.distinguished_name
        .push(DnType::CommonName, "cdpr lab CA");
    ca.key_usages = vec![
        KeyUsagePurpose::DigitalSignature,
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
    ];
    let ca_key = KeyPair::generate()?;
    let ca_cert = ca.self_signed(&ca_key)?;
    save(dir, "ca.pem", &ca_cert.pem(), false)?;
    save(dir, "ca.key", &ca_key.serialize_pem(), true)?;
    let issuer = Issuer::new(ca, ca_key);
    for role in ROLES {
        let mut p = CertificateParams::new(vec!["localhost".to_string()])?;
        p.subject_alt_names
            .extend(ips.iter().map(|ip| SanType::IpAddress(*ip)));
        p.distinguished_name.push(DnType::CommonName, role);
        p.use_authority_key_identifier_extension = true;
        p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        p.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        let key = KeyPair::generate()?;
        let cert = p.signed_by(&key, &issuer)?;
        save(dir, &format!("{role}.pem"), &cert.pem(), false)?;
        save(dir, &format!("{role}.key"), &key.serialize_pem(), true)?;
    }
    Ok(())
}

fn save(dir: &Path, name: &str, text: &str, private: bool) -> Result<()> {
    use std::os::unix::fs::OpenOptionsExt;
    let path = dir.join(name);
    let mut o = std::fs::OpenOptions::new();
    o.write(true).create(true).truncate(true);
    if private {
        o.mode(0o600);
    }
    let mut f = o
        .open(&path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    std::io::Write::write_all(&mut f, text.as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_a_ca_and_a_certificate_per_role() {
        let dir = std::env::temp_dir().join(format!("cdpr-certs-{}", std::process::id()));
        write(&dir, &["127.0.0.1".parse().unwrap()]).unwrap();
        for role in ROLES {
            let f = files(&dir, role);
            let pem = std::fs::read_to_string(&f.cert).unwrap();
            assert!(pem.starts_with("-----BEGIN CERTIFICATE-----"), "{role}");
            assert!(
                std::fs::read_to_string(&f.key)
                    .unwrap()
                    .contains("PRIVATE KEY")
            );
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&f.key).unwrap().permissions().mode();
            assert_eq!(mode & 0o077, 0, "{role}'s key is private");
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
