//! `fleet certs`: a lab CA and one certificate per identity of a manifest (common name
//! `<component>-<system>`), for Zenoh's mutual TLS. ECDSA P-256 keys, made with rcgen (ring).
//!
//! Named choices (docs/src/guide/lan.md, "Security"):
//! - the router is pinned: only the ground host's `fleet-<ground>` certificate (the router's)
//!   may serve TLS and names addresses (the ground's, 127.0.0.1 and localhost); every other
//!   leaf is for client use only and names none, so no other key can pose as the router, and
//!   clients check its common name too;
//! - bundles: `<certs>/<host>/` holds `ca.pem`, the deny list `revoked.pem` and that host's
//!   identities' certificates and keys only (the ground's also the MAVLink signing
//!   passphrase); `<certs>/operator-<name>/` an operator's. Each host gets its own folder;
//! - the CA's key lives in its own folder (`--ca-dir`, default `<certs>-ca/` beside the
//!   certificate folder),
//!   never among the bundles, with the list of revoked certificates (`revoked.toml`) the deny
//!   list is signed from;
//! - certificates are short-lived (30 days by default): `--renew` makes new ones with the
//!   same CA, `--revoke NAME` adds a certificate to the deny list, which the router refuses at
//!   the handshake.

#[cfg(test)]
use interfaces::manifest::MAVLINK_KEY_FILE as MAVLINK_KEY;
use interfaces::manifest::{Manifest, CRL_FILE};
use rcgen::{
    BasicConstraints, CertificateParams, CertificateRevocationListParams, DnType,
    ExtendedKeyUsagePurpose, IsCa, Issuer, KeyIdMethod, KeyPair, KeyUsagePurpose,
    RevokedCertParams, SerialNumber,
};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum CertsError {
    #[error("making a certificate for {0}: {1}")]
    Make(String, rcgen::Error),
    #[error("{0}: {1}")]
    Io(PathBuf, std::io::Error),
    #[error(
        "{0} exists: pass --force to replace the certificates there (or --renew to keep the CA)"
    )]
    Exists(PathBuf),
    #[error("{0}")]
    Refused(String),
    #[error(transparent)]
    Key(#[from] crate::signing_key::KeyError),
}

/// A certificate and its private key, as PEM text.
#[derive(Debug, Clone)]
pub struct Pem {
    pub cert: String,
    pub key: String,
}

/// A fresh ECDSA P-256 key pair.
fn new_key(cn: &str) -> Result<KeyPair, CertsError> {
    KeyPair::generate_for(&rcgen::PKCS_ECDSA_P256_SHA256)
        .map_err(|e| CertsError::Make(cn.to_owned(), e))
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

fn date(unix: i64) -> time::OffsetDateTime {
    let (y, m, d) = civil(unix);
    rcgen::date_time_ymd(y, m, d)
}

fn validity(p: &mut CertificateParams, now: i64, days: u32) {
    // From yesterday, so that a host whose clock is a little behind accepts it.
    p.not_before = date(now - 86_400);
    p.not_after = date(now + i64::from(days) * 86_400);
}

/// A CA certificate (self-signed) with common name `cn`, valid for `days` from `now` (UNIX s).
pub fn make_ca(
    cn: &str,
    now: i64,
    days: u32,
) -> Result<(Pem, Issuer<'static, KeyPair>), CertsError> {
    let e = |err| CertsError::Make(cn.to_owned(), err);
    let key = new_key(cn)?;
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

/// What a leaf certificate is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Use {
    /// The router's: serves TLS (and joins as a client), names its addresses.
    Router,
    /// Every other identity's: TLS client only, no addresses.
    Client,
}

/// A leaf certificate with common name `cn`, for `usage`, naming `sans` (a router's
/// addresses; none for a client), signed by `issuer` (or self-signed when `issuer` is None),
/// valid from `now - 1 day` for `days`.
pub fn make_leaf(
    cn: &str,
    usage: Use,
    sans: &[String],
    issuer: Option<&Issuer<'_, KeyPair>>,
    now: i64,
    days: u32,
) -> Result<Pem, CertsError> {
    make_leaf_valid(
        cn,
        usage,
        sans,
        issuer,
        now - 86_400,
        now + i64::from(days) * 86_400,
    )
}

/// As [`make_leaf`], valid from `from` to `to` (UNIX s; tests make expired ones).
pub fn make_leaf_valid(
    cn: &str,
    usage: Use,
    sans: &[String],
    issuer: Option<&Issuer<'_, KeyPair>>,
    from: i64,
    to: i64,
) -> Result<Pem, CertsError> {
    let e = |err| CertsError::Make(cn.to_owned(), err);
    let key = new_key(cn)?;
    let mut p = CertificateParams::new(sans.to_vec()).map_err(e)?;
    p.distinguished_name.push(DnType::CommonName, cn);
    p.is_ca = IsCa::ExplicitNoCa;
    p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    p.extended_key_usages = match usage {
        Use::Router => vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ],
        Use::Client => vec![ExtendedKeyUsagePurpose::ClientAuth],
    };
    p.not_before = date(from);
    p.not_after = date(to);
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
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).map_err(|e| CertsError::Io(d.to_owned(), e))?;
    }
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

/// A revoked certificate, as the CA folder's `revoked.toml` lists it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Revoked {
    /// Its common name when it was revoked.
    pub name: String,
    /// Its serial, `aa:bb:...`.
    pub serial: String,
    /// When it was revoked (UNIX s).
    pub at: i64,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct RevokedFile {
    #[serde(default)]
    revoked: Vec<Revoked>,
}

/// A certificate the CA issued, as the CA folder's `issued.toml` lists it: `--revoke NAME`
/// revokes every one of that name still valid, so a leaked older key is refused too.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Issued {
    pub name: String,
    pub serial: String,
    /// When it expires (UNIX s).
    pub not_after: i64,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct IssuedFile {
    #[serde(default)]
    issued: Vec<Issued>,
}

/// The serial (`aa:bb:...`) and expiry (UNIX s) of a PEM certificate.
fn serial_of(file: &Path, pem: &[u8]) -> Result<(String, i64), CertsError> {
    use x509_parser::prelude::*;
    let bad = |e: String| CertsError::Refused(format!("{}: {e}", file.display()));
    let (_, p) = parse_x509_pem(pem).map_err(|e| bad(e.to_string()))?;
    let (_, c) = parse_x509_certificate(&p.contents).map_err(|e| bad(e.to_string()))?;
    Ok((c.raw_serial_as_string(), c.validity().not_after.timestamp()))
}

/// The CA folder: its certificate, key and list of revoked certificates.
#[derive(Debug, Clone)]
pub struct CaDir(pub PathBuf);

impl CaDir {
    fn cert(&self) -> PathBuf {
        self.0.join("ca.pem")
    }
    fn key(&self) -> PathBuf {
        self.0.join("ca.key")
    }
    fn revoked(&self) -> PathBuf {
        self.0.join("revoked.toml")
    }
    fn issued(&self) -> PathBuf {
        self.0.join("issued.toml")
    }

    pub fn issued_list(&self) -> Result<Vec<Issued>, CertsError> {
        match std::fs::read_to_string(self.issued()) {
            Ok(t) => toml::from_str::<IssuedFile>(&t)
                .map(|f| f.issued)
                .map_err(|e| CertsError::Refused(format!("{}: {e}", self.issued().display()))),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
            Err(e) => Err(CertsError::Io(self.issued(), e)),
        }
    }

    fn write_issued(&self, list: Vec<Issued>) -> Result<(), CertsError> {
        let text = toml::to_string(&IssuedFile { issued: list })
            .map_err(|e| CertsError::Refused(e.to_string()))?;
        write(
            &self.issued(),
            &format!(
                "# Certificates issued by `fleet certs` (revoked by name with --revoke).\n{text}"
            ),
            false,
        )
    }

    /// The CA to sign with, read back: (its certificate's PEM, the issuer).
    pub fn issuer(&self) -> Result<(String, Issuer<'static, KeyPair>), CertsError> {
        let read =
            |p: PathBuf| std::fs::read_to_string(&p).map_err(|e| CertsError::Io(p.clone(), e));
        let cert = read(self.cert())?;
        let key = KeyPair::from_pem(&read(self.key())?)
            .map_err(|e| CertsError::Make("the CA".into(), e))?;
        let issuer = Issuer::from_ca_cert_pem(&cert, key)
            .map_err(|e| CertsError::Make("the CA".into(), e))?;
        Ok((cert, issuer))
    }

    pub fn revoked_list(&self) -> Result<Vec<Revoked>, CertsError> {
        match std::fs::read_to_string(self.revoked()) {
            Ok(t) => toml::from_str::<RevokedFile>(&t)
                .map(|f| f.revoked)
                .map_err(|e| CertsError::Refused(format!("{}: {e}", self.revoked().display()))),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
            Err(e) => Err(CertsError::Io(self.revoked(), e)),
        }
    }
}

/// The deny list (a PEM CRL signed by the CA) of `revoked`, issued at `now`.
pub fn make_crl(
    issuer: &Issuer<'_, KeyPair>,
    revoked: &[Revoked],
    now: i64,
) -> Result<String, CertsError> {
    let e = |err| CertsError::Make("the deny list".into(), err);
    let mut certs = Vec::new();
    for r in revoked {
        let bytes: Result<Vec<u8>, _> = r
            .serial
            .split(':')
            .map(|h| u8::from_str_radix(h, 16))
            .collect();
        let bytes = bytes.map_err(|_| {
            CertsError::Refused(format!("revoked serial `{}` is not hex", r.serial))
        })?;
        certs.push(RevokedCertParams {
            serial_number: SerialNumber::from_slice(&bytes),
            revocation_time: date(r.at),
            reason_code: Some(rcgen::RevocationReason::KeyCompromise),
            invalidity_date: None,
        });
    }
    let p = CertificateRevocationListParams {
        this_update: date(now - 86_400),
        next_update: date(now + 365 * 86_400),
        crl_number: SerialNumber::from(now.max(1) as u64),
        issuing_distribution_point: None,
        revoked_certs: certs,
        key_identifier_method: KeyIdMethod::Sha256,
    };
    p.signed_by(issuer).map_err(e)?.pem().map_err(e)
}

/// The default CA folder of a manifest: `<certs>-ca/` beside its certificate folder (for
/// `certs = "../certs/lab"`: `../certs/lab-ca/`), never inside it.
pub fn default_ca_dir(m: &Manifest) -> PathBuf {
    let certs = &m.security.certs;
    let name = certs
        .file_name()
        .map_or_else(|| "certs".into(), |n| n.to_string_lossy().into_owned());
    certs
        .parent()
        .unwrap_or(Path::new("."))
        .join(format!("{name}-ca"))
}

fn refuse_ca_among_bundles(out: &Path, ca: &CaDir) -> Result<(), CertsError> {
    // Absolute and without `.` or `..`, by the path's text (the folders need not exist yet).
    let abs = |p: &Path| {
        let full = std::env::current_dir()
            .map(|d| d.join(p))
            .unwrap_or_else(|_| p.to_owned());
        let mut n = PathBuf::new();
        for c in full.components() {
            match c {
                std::path::Component::ParentDir => {
                    n.pop();
                }
                std::path::Component::CurDir => {}
                other => n.push(other),
            }
        }
        n
    };
    if abs(&ca.0).starts_with(abs(out)) {
        return Err(CertsError::Refused(format!(
            "--ca-dir {} is inside the certificate folder {}: the hosts get that folder, and the CA's key must stay off them",
            ca.0.display(),
            out.display()
        )));
    }
    Ok(())
}

/// What `fleet certs` does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// A new CA and new certificates.
    Create { force: bool },
    /// New certificates signed by the existing CA (the deny list kept).
    Renew,
}

/// Writes the bundles of every host (and operator) of `m` into `out` and, for
/// [`Action::Create`], a new CA into `ca`. Returns the files written.
pub fn write_all(
    m: &Manifest,
    out: &Path,
    ca: &CaDir,
    now: i64,
    days: u32,
    action: Action,
) -> Result<Vec<PathBuf>, CertsError> {
    refuse_ca_among_bundles(out, ca)?;
    let mut written = Vec::new();
    let (ca_pem, issuer) = match action {
        Action::Create { force } => {
            if ca.cert().exists() && !force {
                return Err(CertsError::Exists(ca.cert()));
            }
            let (pem, issuer) =
                make_ca(&format!("{} lab CA", m.name), now, 3650.min(days.max(365)))?;
            write(&ca.cert(), &pem.cert, false)?;
            write(&ca.key(), &pem.key, true)?;
            write(
                &ca.revoked(),
                "# Certificates revoked by `fleet certs --revoke`.\n",
                false,
            )?;
            written.extend([ca.cert(), ca.key(), ca.revoked()]);
            (pem.cert, issuer)
        }
        Action::Renew => ca.issuer()?,
    };
    let crl = make_crl(&issuer, &ca.revoked_list()?, now)?;
    let ground = interfaces::manifest::Identity::fleet(&m.ground);
    let mut issued = match action {
        Action::Create { .. } => Vec::new(),
        Action::Renew => ca.issued_list()?,
    };
    let mut record = |cn: &str, f: &Path, pem: &str| -> Result<(), CertsError> {
        let (serial, not_after) = serial_of(f, pem.as_bytes())?;
        issued.push(Issued {
            name: cn.to_owned(),
            serial,
            not_after,
        });
        Ok(())
    };
    let bundle = |dir: PathBuf, written: &mut Vec<PathBuf>| -> Result<(), CertsError> {
        write(&dir.join("ca.pem"), &ca_pem, false)?;
        write(&dir.join(CRL_FILE), &crl, false)?;
        written.extend([dir.join("ca.pem"), dir.join(CRL_FILE)]);
        Ok(())
    };
    for host in &m.hosts {
        let dir = out.join(&host.name);
        bundle(dir.clone(), &mut written)?;
        for (id, h) in m.identities() {
            if h.name != host.name {
                continue;
            }
            let cn = id.common_name();
            let pem = if id == ground {
                let sans = vec![
                    h.address.to_string(),
                    "127.0.0.1".to_owned(),
                    "localhost".to_owned(),
                ];
                make_leaf(&cn, Use::Router, &sans, Some(&issuer), now, days)?
            } else {
                make_leaf(&cn, Use::Client, &[], Some(&issuer), now, days)?
            };
            let f = Manifest::files_in(&dir, &cn);
            write(&f.cert, &pem.cert, false)?;
            write(&f.key, &pem.key, true)?;
            record(&cn, &f.cert, &pem.cert)?;
            written.extend([f.cert, f.key]);
        }
    }
    for o in &m.security.operators {
        let dir = out.join(format!("{}{o}", interfaces::orders::OPERATOR_PREFIX));
        bundle(dir.clone(), &mut written)?;
        let cn = format!("{}{o}", interfaces::orders::OPERATOR_PREFIX);
        let pem = make_leaf(&cn, Use::Client, &[], Some(&issuer), now, days)?;
        let f = Manifest::files_in(&dir, &cn);
        write(&f.cert, &pem.cert, false)?;
        write(&f.key, &pem.key, true)?;
        record(&cn, &f.cert, &pem.cert)?;
        written.extend([f.cert, f.key]);
    }
    // Expired ones need no revoking: the list keeps the valid ones.
    issued.retain(|i| i.not_after >= now);
    ca.write_issued(issued)?;
    written.push(ca.issued());
    // The MAVLink signing passphrase, in the ground's bundle: kept on renewal (the ground
    // stations have it), new with a new CA.
    let mav = out
        .join(&m.ground)
        .join(interfaces::manifest::MAVLINK_KEY_FILE);
    if matches!(action, Action::Create { .. }) || !mav.exists() {
        crate::signing_key::write_new_key(&mav, true)?;
        written.push(mav);
    }
    Ok(written)
}

/// Revokes the certificates of common name `name`: every one the CA issued under that name
/// and still valid (`issued.toml`), and the one in the bundles under `out`. Their serials go to
/// the CA folder's list, and a new deny list to every bundle. Returns the serials revoked.
/// Revoke before renewing: the renewed certificate is then the only valid one.
pub fn revoke(
    m: &Manifest,
    out: &Path,
    ca: &CaDir,
    name: &str,
    now: i64,
) -> Result<Vec<String>, CertsError> {
    refuse_ca_among_bundles(out, ca)?;
    let (_, issuer) = ca.issuer()?;
    let mut serials: Vec<String> = ca
        .issued_list()?
        .into_iter()
        .filter(|i| i.name == name && i.not_after >= now)
        .map(|i| i.serial)
        .collect();
    if let Some(file) = bundles(m, out)
        .into_iter()
        .map(|d| d.join(format!("{name}.pem")))
        .find(|p| p.exists())
    {
        let pem = std::fs::read(&file).map_err(|e| CertsError::Io(file.clone(), e))?;
        serials.push(serial_of(&file, &pem)?.0);
    }
    serials.sort();
    serials.dedup();
    if serials.is_empty() {
        return Err(CertsError::Refused(format!(
            "no certificate `{name}` issued by the CA in {} nor in the bundles under {}",
            ca.0.display(),
            out.display()
        )));
    }
    let mut list = ca.revoked_list()?;
    for serial in &serials {
        if !list.iter().any(|r| r.serial == *serial) {
            list.push(Revoked {
                name: name.to_owned(),
                serial: serial.clone(),
                at: now,
            });
        }
    }
    let text = toml::to_string(&RevokedFile {
        revoked: list.clone(),
    })
    .map_err(|e| CertsError::Refused(e.to_string()))?;
    write(
        &ca.revoked(),
        &format!("# Certificates revoked by `fleet certs --revoke`.\n{text}"),
        false,
    )?;
    let crl = make_crl(&issuer, &list, now)?;
    for d in bundles(m, out) {
        if d.exists() {
            write(&d.join(CRL_FILE), &crl, false)?;
        }
    }
    Ok(serials)
}

/// The bundle folders of `m` under `out`.
fn bundles(m: &Manifest, out: &Path) -> Vec<PathBuf> {
    m.hosts
        .iter()
        .map(|h| out.join(&h.name))
        .chain(
            m.security
                .operators
                .iter()
                .map(|o| out.join(format!("{}{o}", interfaces::orders::OPERATOR_PREFIX))),
        )
        .collect()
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
        let leaf = make_leaf("controller-2", Use::Client, &[], Some(&issuer), now, 30).unwrap();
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
        let own = make_leaf("controller-2", Use::Client, &[], None, now, 30).unwrap();
        assert!(matches!(
            check_certificate(p, ca.cert.as_bytes(), p, own.cert.as_bytes(), &id, now),
            Err(CertProblem::NotSigned { .. })
        ));
        // Signed by another CA with the same name as the lab's.
        let (_, other_ca) = make_ca("test CA", now, 30).unwrap();
        let forged = make_leaf("controller-2", Use::Client, &[], Some(&other_ca), now, 30).unwrap();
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

    /// A manifest like the example's, its certificates in a folder of the test's own.
    fn manifest(tag: &str) -> (Manifest, PathBuf) {
        let dir = std::env::temp_dir().join(format!("certs-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let lab = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/lab.toml");
        let text = std::fs::read_to_string(&lab).unwrap();
        let scenario = std::fs::canonicalize(lab.parent().unwrap().join("paper.toml")).unwrap();
        let text = text
            .replace(
                "scenario = \"paper.toml\"",
                &format!("scenario = \"{}\"", scenario.display()),
            )
            .replace("certs = \"../certs/lab\"", "certs = \"certs\"")
            .replace("enabled = true", "enabled = true\noperators = [\"alice\"]");
        let file = dir.join("lab.toml");
        std::fs::write(&file, text).unwrap();
        (Manifest::from_file(&file).unwrap(), dir)
    }

    fn parse(pem: &[u8]) -> Vec<u8> {
        x509_parser::pem::parse_x509_pem(pem).unwrap().1.contents
    }

    #[test]
    fn only_the_router_serves_keys_are_p256_and_the_deny_list_revokes() {
        use x509_parser::prelude::*;
        let (m, dir) = manifest("pin");
        let now = interfaces::manifest::unix_now();
        let ca = CaDir(default_ca_dir(&m));
        let out = m.security.certs.clone();
        // The CA folder among the bundles is refused.
        let r = write_all(
            &m,
            &out,
            &CaDir(out.join("ca")),
            now,
            30,
            Action::Create { force: false },
        );
        assert!(matches!(r, Err(CertsError::Refused(_))), "{r:?}");
        write_all(&m, &out, &ca, now, 30, Action::Create { force: false }).unwrap();
        assert!(ca.0.join("ca.key").exists());
        let mut keys = Vec::new();
        let mut stack = vec![out.clone()];
        while let Some(d) = stack.pop() {
            for e in std::fs::read_dir(&d).unwrap().flatten() {
                if e.path().is_dir() {
                    stack.push(e.path());
                } else if e.path().extension().is_some_and(|x| x == "key") {
                    keys.push(e.file_name().to_string_lossy().into_owned());
                }
            }
        }
        assert!(!keys.contains(&"ca.key".to_owned()), "{keys:?}");
        // Each host's bundle: its own identities only (robot 3's host: its fleet identity, its
        // bridge and its controller).
        let mut r3: Vec<String> = std::fs::read_dir(out.join("robot3"))
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        r3.sort();
        assert_eq!(
            r3,
            [
                "ca.pem",
                "controller-3.key",
                "controller-3.pem",
                "fleet-robot3.key",
                "fleet-robot3.pem",
                "revoked.pem",
                "robot-bridge-3.key",
                "robot-bridge-3.pem"
            ]
        );
        assert!(out.join("ground").join(MAVLINK_KEY).exists());
        assert!(out.join("operator-alice/operator-alice.pem").exists());
        let eku = |file: PathBuf| {
            let der = parse(&std::fs::read(file).unwrap());
            let (_, c) = parse_x509_certificate(&der).unwrap();
            let e = c.extended_key_usage().unwrap().unwrap().value.clone();
            let sans = c
                .subject_alternative_name()
                .unwrap()
                .map_or(0, |s| s.value.general_names.len());
            let p256 = c
                .public_key()
                .algorithm
                .parameters
                .as_ref()
                .and_then(|p| p.as_oid().ok())
                == Some(x509_parser::oid_registry::OID_EC_P256);
            (e.server_auth, e.client_auth, sans, p256)
        };
        assert_eq!(
            eku(out.join("ground/fleet-ground.pem")),
            (true, true, 3, true)
        );
        for f in [
            "ground/recorder-0.pem",
            "ground/camera-localizer-0.pem",
            "robot3/fleet-robot3.pem",
            "robot3/robot-bridge-3.pem",
            "operator-alice/operator-alice.pem",
        ] {
            assert_eq!(eku(out.join(f)), (false, true, 0, true), "{f}");
        }
        // Clients pin the router's name; the router lists the deny list.
        let b3 = interfaces::manifest::Identity {
            component: interfaces::Component::RobotBridge,
            system: "3".into(),
        };
        let s = m.net_settings(&b3, false, now).unwrap();
        assert_eq!(
            s.connect,
            [format!(
                "tls/192.168.50.1:7447#server_common_name=fleet-ground;revocation_list_file={}",
                out.join("robot3/revoked.pem").display()
            )]
        );
        let r = m.launcher_settings(false, now).unwrap();
        assert_eq!(
            r.listen,
            [format!(
                "tls/192.168.50.1:7447#revocation_list_file={}",
                out.join("ground/revoked.pem").display()
            )]
        );
        assert!(m.operator_settings("alice", false, now).is_ok());
        assert!(m.operator_settings("mallory", false, now).is_err());
        // Revoked: its serial in every bundle's deny list, and the component refuses to start.
        let old_pem = std::fs::read(out.join("robot3/robot-bridge-3.pem")).unwrap();
        // Renewed first (the leaked key is the older one): revoking the name revokes both.
        write_all(&m, &out, &ca, now, 30, Action::Renew).unwrap();
        let older = serial_of(Path::new("x"), &old_pem).unwrap().0;
        let revoked = revoke(&m, &out, &ca, "robot-bridge-3", now).unwrap();
        assert!(revoked.contains(&older), "{revoked:?}");
        assert_eq!(revoked.len(), 2, "{revoked:?}");
        let serial = revoked.iter().find(|s| **s != older).unwrap().clone();
        let crl = std::fs::read(out.join("robot1/revoked.pem")).unwrap();
        let ca_pem = std::fs::read(out.join("robot1/ca.pem")).unwrap();
        let listed = interfaces::manifest::revoked_serials(Path::new("x"), &crl, &ca_pem).unwrap();
        let mut listed = listed;
        listed.sort();
        assert_eq!(listed, revoked);
        let e = m.net_settings(&b3, false, now).unwrap_err();
        assert!(e.contains("revoked") && e.contains(&serial), "{e}");
        // Renewed with the same CA: a new serial passes; the list is kept.
        let old_ca = std::fs::read(out.join("robot3/ca.pem")).unwrap();
        write_all(&m, &out, &ca, now, 30, Action::Renew).unwrap();
        assert_eq!(std::fs::read(out.join("robot3/ca.pem")).unwrap(), old_ca);
        assert!(m.net_settings(&b3, false, now).is_ok());
        let crl = std::fs::read(out.join("robot3/revoked.pem")).unwrap();
        let mut kept =
            interfaces::manifest::revoked_serials(Path::new("x"), &crl, &old_ca).unwrap();
        kept.sort();
        assert_eq!(kept, revoked);
        assert!(revoked.contains(&serial));
        // A deny list signed by another CA is not believed.
        let (_, other) = make_ca("other", now, 30).unwrap();
        let forged = make_crl(&other, &[], now).unwrap();
        assert!(
            interfaces::manifest::revoked_serials(Path::new("x"), forged.as_bytes(), &old_ca)
                .is_err()
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
