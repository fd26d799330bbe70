//! `fleet certs`: a lab CA and one certificate per identity of a manifest (common name
//! `<component>-<system>`), for Zenoh's mutual TLS. ECDSA P-256 keys, made with rcgen (ring).

use interfaces::manifest::Manifest;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum CertsError {
    #[error("making a certificate for {0}: {1}")]
    Make(String, rcgen::Error),
    #[error("{0}: {1}")]
    Io(PathBuf, std::io::Error),
    #[error("{0} exists: pass --force to replace the certificates there")]
    Exists(PathBuf),
}

/// A certificate and its private key, as PEM text.
#[derive(Debug, Clone)]
pub struct Pem {
    pub cert: String,
    pub key: String,
}

/// (year, month, day) of a UNIX time (proleptic Gregorian; Hinnant's civil_from_days).
fn civil(unix: i64) -> (i32, u8, u8) {
    let z = unix.div_euclid(86_400) + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u8;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u8;
    let y = (yoe + era * 400 + i64::from(m <= 2)) as i32;
    (y, m, d)
}

fn validity(p: &mut CertificateParams, now: i64, days: u32) {
    // From yesterday, so that a host whose clock is a little behind accepts it.
    let (y, m, d) = civil(now - 86_400);
    p.not_before = rcgen::date_time_ymd(y, m, d);
    let (y, m, d) = civil(now + i64::from(days) * 86_400);
    p.not_after = rcgen::date_time_ymd(y, m, d);
}

/// A CA certificate (self-signed) with common name `cn`, valid for `days` from `now` (UNIX s).
pub fn make_ca(
    cn: &str,
    now: i64,
    days: u32,
) -> Result<(Pem, Issuer<'static, KeyPair>), CertsError> {
    let e = |err| CertsError::Make(cn.to_owned(), err);
    let key = KeyPair::generate().map_err(e)?;
    let mut p = CertificateParams::new(Vec::<String>::new()).map_err(e)?;
    p.distinguished_name.push(DnType::CommonName, cn);
    p.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    p.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    validity(&mut p, now, days);
    let cert = p.self_signed(&key).map_err(e)?;
    let pem = Pem {
        cert: cert.pem(),
        key: key.serialize_pem(),
    };
    Ok((pem, Issuer::new(p, key)))
}

/// A leaf certificate for TLS server and client use, common name `cn`, the names and
/// addresses of `sans`, signed by `issuer` (or self-signed when `issuer` is None).
pub fn make_leaf(
    cn: &str,
    sans: &[String],
    issuer: Option<&Issuer<'_, KeyPair>>,
    now: i64,
    days: u32,
) -> Result<Pem, CertsError> {
    let e = |err| CertsError::Make(cn.to_owned(), err);
    let key = KeyPair::generate().map_err(e)?;
    let mut p = CertificateParams::new(sans.to_vec()).map_err(e)?;
    p.distinguished_name.push(DnType::CommonName, cn);
    p.is_ca = IsCa::ExplicitNoCa;
    p.key_usages = vec![
        KeyUsagePurpose::DigitalSignature,
        KeyUsagePurpose::KeyEncipherment,
    ];
    p.extended_key_usages = vec![
        ExtendedKeyUsagePurpose::ServerAuth,
        ExtendedKeyUsagePurpose::ClientAuth,
    ];
    validity(&mut p, now, days);
    let cert = match issuer {
        Some(i) => p.signed_by(&key, i).map_err(e)?,
        None => p.self_signed(&key).map_err(e)?,
    };
    Ok(Pem {
        cert: cert.pem(),
        key: key.serialize_pem(),
    })
}

fn write(path: &Path, text: &str, private: bool) -> Result<(), CertsError> {
    use std::io::Write as _;
    use std::os::unix::fs::OpenOptionsExt as _;
    let mut o = std::fs::OpenOptions::new();
    o.write(true).create(true).truncate(true);
    if private {
        o.mode(0o600);
    }
    let mut f = o
        .open(path)
        .map_err(|e| CertsError::Io(path.to_owned(), e))?;
    if private {
        // `mode` applies only to a new file: a replaced key is made private too.
        use std::os::unix::fs::PermissionsExt as _;
        f.set_permissions(std::fs::Permissions::from_mode(0o600))
            .map_err(|e| CertsError::Io(path.to_owned(), e))?;
    }
    f.write_all(text.as_bytes())
        .map_err(|e| CertsError::Io(path.to_owned(), e))
}

/// Writes `ca.pem`, `ca.key` and `<common name>.pem` / `.key` for every identity of `m` into
/// `out`. Each certificate names its host's address (and 127.0.0.1 and localhost, for a fleet
/// run on one machine) as subject alternative names: clients check the router's name.
/// Returns the files written.
pub fn write_all(
    m: &Manifest,
    out: &Path,
    now: i64,
    days: u32,
    force: bool,
) -> Result<Vec<PathBuf>, CertsError> {
    std::fs::create_dir_all(out).map_err(|e| CertsError::Io(out.to_owned(), e))?;
    let ca_file = out.join("ca.pem");
    if ca_file.exists() && !force {
        return Err(CertsError::Exists(ca_file));
    }
    let (ca, issuer) = make_ca(&format!("{} lab CA", m.name), now, days)?;
    let mut written = Vec::new();
    write(&ca_file, &ca.cert, false)?;
    written.push(ca_file);
    let ca_key = out.join("ca.key");
    write(&ca_key, &ca.key, true)?;
    written.push(ca_key);
    for (id, host) in m.identities() {
        let cn = id.common_name();
        let sans = vec![
            host.address.to_string(),
            "127.0.0.1".to_owned(),
            "localhost".to_owned(),
        ];
        let pem = make_leaf(&cn, &sans, Some(&issuer), now, days)?;
        let c = out.join(format!("{cn}.pem"));
        write(&c, &pem.cert, false)?;
        let k = out.join(format!("{cn}.key"));
        write(&k, &pem.key, true)?;
        written.extend([c, k]);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn civil_dates_match_known_days() {
        assert_eq!(civil(0), (1970, 1, 1));
        // 2000-03-01 (after a leap day) and 2026-12-21.
        assert_eq!(civil(951_868_800), (2000, 3, 1));
        assert_eq!(civil(1_797_811_200), (2026, 12, 21));
        assert_eq!(civil(-86_400), (1969, 12, 31));
    }

    #[test]
    fn a_leaf_signed_by_the_ca_passes_the_check_and_a_self_signed_one_does_not() {
        use interfaces::manifest::{check_certificate, CertProblem, Identity};
        let now = 1_797_811_200;
        let (ca, issuer) = make_ca("test CA", now, 30).unwrap();
        let id = Identity {
            component: interfaces::Component::Controller,
            system: "2".into(),
        };
        let leaf = make_leaf(
            "controller-2",
            &["127.0.0.1".into()],
            Some(&issuer),
            now,
            30,
        )
        .unwrap();
        let p = Path::new("x.pem");
        let ok =
            check_certificate(p, ca.cert.as_bytes(), p, leaf.cert.as_bytes(), &id, now).unwrap();
        assert_eq!(ok.common_name, "controller-2");
        // Another role's certificate, signed by the same CA.
        let other = Identity {
            component: interfaces::Component::RobotBridge,
            system: "2".into(),
        };
        assert!(matches!(
            check_certificate(p, ca.cert.as_bytes(), p, leaf.cert.as_bytes(), &other, now),
            Err(CertProblem::WrongName { .. })
        ));
        // Self-signed with the right name.
        let own = make_leaf("controller-2", &[], None, now, 30).unwrap();
        assert!(matches!(
            check_certificate(p, ca.cert.as_bytes(), p, own.cert.as_bytes(), &id, now),
            Err(CertProblem::NotSigned { .. })
        ));
        // Signed by another CA with the same name as the lab's.
        let (_, other_ca) = make_ca("test CA", now, 30).unwrap();
        let forged = make_leaf("controller-2", &[], Some(&other_ca), now, 30).unwrap();
        assert!(matches!(
            check_certificate(p, ca.cert.as_bytes(), p, forged.cert.as_bytes(), &id, now),
            Err(CertProblem::NotSigned { .. })
        ));
        // Expired: checked 40 days on.
        assert!(matches!(
            check_certificate(
                p,
                ca.cert.as_bytes(),
                p,
                leaf.cert.as_bytes(),
                &id,
                now + 40 * 86_400
            ),
            Err(CertProblem::Expired { .. })
        ));
    }
}
