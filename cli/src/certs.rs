//! `warpzone certs`: the TLS material and tokens a deployment needs, made once into a folder
//! (a Compose volume, or files to load into Kubernetes Secrets): a CA, a server certificate
//! it signed for the services' host names, the server's key, a random token, and in
//! `evaluators/` a second token for the learner and its evaluators only (evaluation reports
//! choose the best checkpoint, so actors must not be able to send them). Servers then serve
//! TLS and demand the token; clients trust the CA and send it.

use std::io::Read;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;

/// The files `certs` writes, by name.
const CA: &str = "ca.pem";
const CERT: &str = "server.pem";
const KEY: &str = "server.key";
const TOKEN: &str = "token";
/// The evaluators' token, in its own folder so it can be its own Secret.
const EVAL_TOKEN: &str = "evaluators/eval-token";

#[derive(Args, Debug)]
pub struct CertsArgs {
    /// Folder to write ca.pem, server.pem, server.key, token and evaluators/eval-token into.
    #[arg(long)]
    out: PathBuf,
    /// Host names (or IPs) clients dial the servers by, e.g. replay-server; repeatable.
    /// localhost, 127.0.0.1 and ::1 are always included.
    #[arg(long = "host")]
    hosts: Vec<String>,
    /// Replace files already there (default: keep a complete set, so re-running is safe).
    #[arg(long)]
    force: bool,
}

/// Writes the set, or keeps a complete one already in `--out`; an evaluators' token missing
/// beside a kept set (one made before there was one) is added.
pub fn run(a: &CertsArgs) -> Result<()> {
    let paths = [CA, CERT, KEY, TOKEN].map(|n| a.out.join(n));
    let eval = a.out.join(EVAL_TOKEN);
    let present = paths.iter().filter(|p| p.exists()).count();
    if present == paths.len() && !a.force {
        if !eval.exists() {
            make_dir(&a.out.join("evaluators"))?;
            write(&eval, random_token()?.as_bytes(), 0o600)?;
            println!(
                "certs: kept the set in {} and added an evaluators' token",
                a.out.display()
            );
        } else {
            println!("certs: kept the set in {}", a.out.display());
        }
        return Ok(());
    }
    if present > 0 && !a.force {
        bail!(
            "{} holds part of a certificate set; pass --force to replace it",
            a.out.display()
        );
    }
    make_dir(&a.out.join("evaluators"))?;
    let set = generate(&a.hosts)?;
    write(&paths[0], set.ca.as_bytes(), 0o644)?;
    write(&paths[1], set.cert.as_bytes(), 0o644)?;
    write(&paths[2], set.key.as_bytes(), 0o600)?;
    write(&paths[3], set.token.as_bytes(), 0o600)?;
    write(&eval, random_token()?.as_bytes(), 0o600)?;
    println!(
        "certs: wrote a CA, a server certificate for {}, a token and an evaluators' token into {}",
        set.hosts.join(", "),
        a.out.display()
    );
    Ok(())
}

fn make_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))
}

/// PEM texts and the token of one deployment.
struct Set {
    ca: String,
    cert: String,
    key: String,
    token: String,
    hosts: Vec<String>,
}

fn generate(extra_hosts: &[String]) -> Result<Set> {
    use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, Issuer, KeyPair};
    let mut hosts: Vec<String> = ["localhost", "127.0.0.1", "::1"].map(String::from).into();
    for h in extra_hosts {
        if h.trim().is_empty() {
            bail!("--host is empty; give a host name or IP the servers are dialled by");
        }
        if !hosts.contains(h) {
            hosts.push(h.clone());
        }
    }
    let mut ca_params = CertificateParams::new(Vec::<String>::new())?;
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca_params
        .distinguished_name
        .push(DnType::CommonName, "warpzone deployment CA");
    let ca_key = KeyPair::generate()?;
    let ca = ca_params.self_signed(&ca_key)?;
    let mut params = CertificateParams::new(hosts.clone())
        .with_context(|| format!("a --host is not a valid DNS name or IP: {hosts:?}"))?;
    params
        .distinguished_name
        .push(DnType::CommonName, "warpzone server");
    let key = KeyPair::generate()?;
    let cert = params.signed_by(&key, &Issuer::new(ca_params, ca_key))?;
    Ok(Set {
        ca: ca.pem(),
        cert: cert.pem(),
        key: key.serialize_pem(),
        token: random_token()?,
        hosts,
    })
}

/// 24 random bytes from the kernel, as 48 hex digits.
fn random_token() -> Result<String> {
    let mut bytes = [0u8; 24];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .context("cannot read /dev/urandom for the token")?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

fn write(path: &Path, data: &[u8], mode: u32) -> Result<()> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(mode)
        .open(path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    f.write_all(data)
        .with_context(|| format!("cannot write {}", path.display()))
}
