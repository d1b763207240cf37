//! Transport security of every warpzone server and client (a shared bearer token and TLS),
//! and the protocol-version check that goes with it on every request.
//!
//! A process installs its [`Security`] once at start (the binary reads it from the
//! environment with [`Security::from_env`]); every server built with [`server_builder`] and
//! every channel made with [`endpoint`] then follows it, so no component can forget it.
//! Without anything installed, servers and clients speak plaintext without a token, which is
//! what loopback runs want.
//!
//! - `WARPZONE_TOKEN`: servers refuse requests that don't carry it (`authorization: Bearer`);
//!   clients send it. The gRPC health service stays open so probes need no secret.
//! - `WARPZONE_TLS_CERT` + `WARPZONE_TLS_KEY` (PEM files): servers serve TLS.
//! - `WARPZONE_TLS_CA` (PEM file): clients trust this CA and connect with TLS; an address
//!   written `https://...` also means TLS (with the web PKI roots when no CA is given).
//! - `WARPZONE_TLS_DOMAIN`: the name to check the server certificate against, when the
//!   address is an IP or a name the certificate doesn't carry.
//! - `WARPZONE_TOKEN_FILE`: a file holding the token (a mounted secret), instead of
//!   `WARPZONE_TOKEN`.
//! - `WARPZONE_INSECURE=1` (`--insecure`): allow what is refused otherwise, with a warning.
//! - `WARPZONE_EVAL_TOKEN` (or `WARPZONE_EVAL_TOKEN_FILE`): the evaluators' own secret. A
//!   learner that has a token takes evaluation reports (which choose `best.safetensors`)
//!   only with this one too, so an actor's token cannot forge them; set it on the learner
//!   and the evaluators only.
//!
//! Fail closed: a server refuses to listen on an address other hosts can reach (anything but
//! loopback) without a token, and a client refuses to send its token in plaintext to a peer
//! other than loopback (an `http://` address, or one without a scheme while no CA is set),
//! unless insecure is set on purpose.

use std::path::PathBuf;
use std::sync::OnceLock;
use tonic::metadata::MetadataValue;
use tonic::service::Interceptor;
use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity, Server, ServerTlsConfig};
use tonic::{Request, Status};

use crate::{PROTOCOL_HEADER, PROTOCOL_VERSION};

/// Errors of setting up transport security or an endpoint.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    /// A PEM file named by a variable could not be read.
    #[error("cannot read {what} {path}: {source}")]
    Read {
        /// The variable that named the file, e.g. `WARPZONE_TLS_CA`.
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Only one of the certificate and key variables is set: (the set one, the missing one).
    #[error("{0} is set but {1} is not: set both to serve TLS")]
    Half(&'static str, &'static str),
    /// The token is the empty string.
    #[error("WARPZONE_TOKEN is set but empty: unset it or give it a value")]
    EmptyToken,
    /// The token cannot be sent in an `authorization` header.
    #[error("WARPZONE_TOKEN is not a valid header value: use printable ASCII only")]
    BadToken,
    /// An address [`endpoint`] cannot turn into a URI.
    #[error("invalid address {addr:?}: {reason} (write host:port or http(s)://host:port)")]
    Address {
        /// The address as given.
        addr: String,
        /// What is wrong with it.
        reason: String,
    },
    /// tonic rejected the server or client TLS configuration.
    #[error("tls set-up failed: {0}")]
    Tls(#[from] tonic::transport::Error),
    /// A server would listen on a non-loopback address without a token.
    #[error(
        "refusing to serve on {addr} without a token: anyone who can reach it could insert \
         data and fetch weights; set WARPZONE_TOKEN (or WARPZONE_TOKEN_FILE) to a shared secret \
         on every component, listen on 127.0.0.1, or pass --insecure (WARPZONE_INSECURE=1) to \
         serve without auth on purpose"
    )]
    OpenWithoutToken {
        /// The listen address.
        addr: std::net::SocketAddr,
    },
    /// A client would send its token in plaintext to a non-loopback peer.
    #[error(
        "refusing to send the token in plaintext to {addr}: use https:// (set WARPZONE_TLS_CA \
         to the CA that signed the server's certificate; then host:port means https too), or \
         pass --insecure (WARPZONE_INSECURE=1) on a network you trust"
    )]
    TokenInPlaintext {
        /// The address as given.
        addr: String,
    },
    /// A server's listener has no local address (the socket is broken).
    #[error("cannot read the listening socket's address: {0}")]
    Listen(std::io::Error),
    /// A token is given directly and as a file: (the variable, the file variable).
    #[error("both {0} and {1} are set: set one")]
    TwoTokens(&'static str, &'static str),
    /// [`install`] was called again with settings different from the installed ones.
    #[error("transport security was already installed with different settings")]
    AlreadyInstalled,
}

/// TLS material, as PEM bytes.
#[derive(Clone, Default, PartialEq, Eq)]
pub struct Tls {
    /// Server certificate chain and key: set on processes that serve TLS.
    pub server: Option<(Vec<u8>, Vec<u8>)>,
    /// CA a client trusts; `None` with TLS on means the web PKI roots.
    pub ca: Option<Vec<u8>>,
    /// Clients connect with TLS even to addresses written without `https://`.
    pub client: bool,
    /// Name checked against the server certificate instead of the address's host.
    pub domain: Option<String>,
}

impl std::fmt::Debug for Tls {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tls")
            .field("server", &self.server.is_some())
            .field("ca", &self.ca.is_some())
            .field("client", &self.client)
            .field("domain", &self.domain)
            .finish()
    }
}

/// What a process's servers demand and its clients present.
#[derive(Clone, Default, PartialEq, Eq)]
pub struct Security {
    token: Option<String>,
    eval_token: Option<String>,
    tls: Tls,
    insecure: bool,
}

impl std::fmt::Debug for Security {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // The token is a secret: never in logs.
        f.debug_struct("Security")
            .field("token", &self.token.as_ref().map(|_| "<set>"))
            .field("eval_token", &self.eval_token.as_ref().map(|_| "<set>"))
            .field("tls", &self.tls)
            .field("insecure", &self.insecure)
            .finish()
    }
}

fn read(what: &'static str, path: PathBuf) -> Result<Vec<u8>, NetError> {
    std::fs::read(&path).map_err(|source| NetError::Read { what, path, source })
}

/// A secret given directly in `direct` or in the file `file` names (one line), not both.
fn token_var(
    var: &impl Fn(&str) -> Option<String>,
    direct: &'static str,
    file: &'static str,
) -> Result<Option<String>, NetError> {
    match (var(direct), var(file)) {
        (Some(_), Some(_)) => Err(NetError::TwoTokens(direct, file)),
        (Some(t), None) => Ok(Some(t)),
        (None, Some(f)) => {
            let bytes = read(file, f.into())?;
            let text = String::from_utf8(bytes).map_err(|_| NetError::BadToken)?;
            Ok(Some(text.trim_end_matches(['\n', '\r']).to_owned()))
        }
        (None, None) => Ok(None),
    }
}

impl Security {
    /// No token, no TLS.
    pub fn none() -> Self {
        Self::default()
    }

    /// Requires and sends `token`.
    pub fn with_token(mut self, token: impl Into<String>) -> Result<Self, NetError> {
        let token = token.into();
        if token.is_empty() {
            return Err(NetError::EmptyToken);
        }
        MetadataValue::try_from(format!("Bearer {token}")).map_err(|_| NetError::BadToken)?;
        self.token = Some(token);
        Ok(self)
    }

    /// Requires `token` on evaluation reports (servers) and sends it with every request
    /// (clients: evaluators).
    pub fn with_eval_token(mut self, token: impl Into<String>) -> Result<Self, NetError> {
        let token = token.into();
        if token.is_empty() {
            return Err(NetError::EmptyToken);
        }
        MetadataValue::try_from(token.as_str()).map_err(|_| NetError::BadToken)?;
        self.eval_token = Some(token);
        Ok(self)
    }

    /// Uses `tls` for servers and clients, replacing any earlier TLS settings.
    pub fn with_tls(mut self, tls: Tls) -> Self {
        self.tls = tls;
        self
    }

    /// Allows serving without a token on a non-loopback address and sending the token in
    /// plaintext (each with a warning).
    pub fn insecure(mut self, insecure: bool) -> Self {
        self.insecure = insecure;
        self
    }

    /// Whether [`Security::insecure`] was set.
    pub fn is_insecure(&self) -> bool {
        self.insecure
    }

    /// The bearer token servers require and clients send; `None` when open.
    pub fn token(&self) -> Option<&str> {
        self.token.as_deref()
    }

    /// The TLS settings.
    pub fn tls(&self) -> &Tls {
        &self.tls
    }

    /// Reads the `WARPZONE_TOKEN` and `WARPZONE_TLS_*` variables (see the module docs).
    pub fn from_env() -> Result<Self, NetError> {
        Self::from_vars(|k| {
            std::env::var(k)
                .ok()
                .filter(|v| !v.is_empty() || k == "WARPZONE_TOKEN")
        })
    }

    /// [`Security::from_env`] over any variable source (tests use a map).
    pub fn from_vars(var: impl Fn(&str) -> Option<String>) -> Result<Self, NetError> {
        let mut s = Security::none();
        if let Some(t) = token_var(&var, "WARPZONE_TOKEN", "WARPZONE_TOKEN_FILE")? {
            s = s.with_token(t)?;
        }
        if let Some(t) = token_var(&var, "WARPZONE_EVAL_TOKEN", "WARPZONE_EVAL_TOKEN_FILE")? {
            s = s.with_eval_token(t)?;
        }
        s.insecure =
            var("WARPZONE_INSECURE").is_some_and(|v| matches!(v.trim(), "1" | "true" | "yes"));
        let cert = var("WARPZONE_TLS_CERT");
        let key = var("WARPZONE_TLS_KEY");
        s.tls.server = match (cert, key) {
            (Some(c), Some(k)) => Some((
                read("WARPZONE_TLS_CERT", c.into())?,
                read("WARPZONE_TLS_KEY", k.into())?,
            )),
            (Some(_), None) => return Err(NetError::Half("WARPZONE_TLS_CERT", "WARPZONE_TLS_KEY")),
            (None, Some(_)) => return Err(NetError::Half("WARPZONE_TLS_KEY", "WARPZONE_TLS_CERT")),
            (None, None) => None,
        };
        if let Some(ca) = var("WARPZONE_TLS_CA") {
            s.tls.ca = Some(read("WARPZONE_TLS_CA", ca.into())?);
            s.tls.client = true;
        }
        s.tls.domain = var("WARPZONE_TLS_DOMAIN");
        Ok(s)
    }
}

static INSTALLED: OnceLock<Security> = OnceLock::new();
static NONE: OnceLock<Security> = OnceLock::new();

/// Sets this process's security; a second call must pass the same settings.
pub fn install(s: Security) -> Result<(), NetError> {
    let got = INSTALLED.get_or_init(|| s.clone());
    if *got == s {
        Ok(())
    } else {
        Err(NetError::AlreadyInstalled)
    }
}

/// This process's security (none until [`install`]).
pub fn current() -> &'static Security {
    INSTALLED
        .get()
        .unwrap_or_else(|| NONE.get_or_init(Security::none))
}

/// HTTP/2 frame size every server and client accepts (the protocol's default is 16 KiB).
/// Sampled batches and weights are megabytes: 1 MiB frames send them in a fraction of the
/// writes and wake-ups (measured: 16% more replay samples/s on 2 cores).
pub const MAX_FRAME_BYTES: u32 = 1 << 20;

/// How often each side of a connection pings the other over HTTP/2, and how long it waits
/// for the answer before closing the connection. Without them a half-open connection (a
/// partition, a peer's host gone) is never noticed: an actor would wait for acks and a
/// learner for batches forever, and a server would keep a vanished client's streams and
/// their buffers. With them a dead link is closed within about 20 s and the clients'
/// reconnect logic takes over.
pub const KEEPALIVE_INTERVAL: std::time::Duration = std::time::Duration::from_secs(10);
/// See [`KEEPALIVE_INTERVAL`].
pub const KEEPALIVE_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(10);

/// Concurrent HTTP/2 streams one connection may open on a server. A component opens a
/// handful (an insert stream, sample streams, a weight watch); the bound stops one client
/// from holding thousands of half-sent requests open.
pub const MAX_STREAMS_PER_CONNECTION: u32 = 64;

/// How long a client waits for a TCP (and TLS) connection before its reconnect loop
/// backs off and tries again.
pub const CONNECT_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(10);

/// Whether a host (an IP or a name, IPv6 with or without brackets) is this machine only.
fn is_loopback_host(host: &str) -> bool {
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host.eq_ignore_ascii_case("localhost")
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// Whether `sec` allows serving on `listen`; `Ok(Some(warning))` when it does only because
/// insecure is set or because the token would travel in plaintext from remote clients.
pub fn check_listen(
    sec: &Security,
    listen: std::net::SocketAddr,
) -> Result<Option<String>, NetError> {
    if listen.ip().is_loopback() {
        return Ok(None);
    }
    match (&sec.token, sec.tls.server.is_some()) {
        (None, _) if sec.insecure => Ok(Some(format!(
            "serving on {listen} without a token (--insecure): anyone who can reach it can insert data and fetch weights"
        ))),
        (None, _) => Err(NetError::OpenWithoutToken { addr: listen }),
        (Some(_), false) => Ok(Some(format!(
            "serving on {listen} with a token but without TLS: remote clients refuse to send the token in plaintext unless --insecure; set WARPZONE_TLS_CERT and WARPZONE_TLS_KEY"
        ))),
        (Some(_), true) => Ok(None),
    }
}

/// Whether `sec` allows a client to call `uri` (already with its scheme): a token goes in
/// plaintext only to loopback, or with insecure set (then `Ok(Some(warning))`).
pub fn check_dial(
    sec: &Security,
    addr: &str,
    uri: &tonic::codegen::http::Uri,
) -> Result<Option<String>, NetError> {
    let plaintext = uri.scheme_str() != Some("https");
    let local = uri.host().is_some_and(is_loopback_host);
    if (sec.token.is_none() && sec.eval_token.is_none()) || !plaintext || local {
        return Ok(None);
    }
    if sec.insecure {
        return Ok(Some(format!(
            "sending the token in plaintext to {addr} (--insecure)"
        )));
    }
    Err(NetError::TokenInPlaintext {
        addr: addr.to_owned(),
    })
}

/// A server builder for `listen`, serving TLS when a certificate is installed, with
/// keepalive pings, a per-connection stream limit, a header size limit and the unary
/// deadline of [`crate::limits::REQUEST_TIMEOUT`] (a caller may set another with
/// `.timeout`); refused by [`check_listen`].
pub fn server_builder(listen: std::net::SocketAddr) -> Result<Server, NetError> {
    if let Some(w) = check_listen(current(), listen)? {
        tracing::warn!("{w}");
    }
    let mut b = Server::builder()
        .max_frame_size(MAX_FRAME_BYTES)
        .http2_keepalive_interval(Some(KEEPALIVE_INTERVAL))
        .http2_keepalive_timeout(Some(KEEPALIVE_TIMEOUT))
        .tcp_keepalive(Some(KEEPALIVE_INTERVAL))
        .max_concurrent_streams(MAX_STREAMS_PER_CONNECTION)
        .http2_max_header_list_size(crate::limits::MAX_HEADER_LIST_BYTES)
        .timeout(crate::limits::REQUEST_TIMEOUT);
    if let Some((cert, key)) = &current().tls.server {
        b = b.tls_config(ServerTlsConfig::new().identity(Identity::from_pem(cert, key)))?;
    }
    Ok(b)
}

/// The endpoint for `addr` (`host:port`, `http://` or `https://`), with TLS as installed.
pub fn endpoint(addr: &str) -> Result<Endpoint, NetError> {
    let sec = current();
    let bad = |reason: String| NetError::Address {
        addr: addr.to_owned(),
        reason,
    };
    let uri = if addr.contains("://") {
        addr.to_owned()
    } else if sec.tls.client {
        format!("https://{addr}")
    } else {
        format!("http://{addr}")
    };
    let tls = uri.starts_with("https://");
    let ep = Endpoint::from_shared(uri).map_err(|e| bad(e.to_string()))?;
    if let Some(w) = check_dial(sec, addr, ep.uri())? {
        tracing::warn!("{w}");
    }
    let mut ep = ep
        .max_frame_size(MAX_FRAME_BYTES)
        .connect_timeout(CONNECT_TIMEOUT)
        .tcp_keepalive(Some(KEEPALIVE_INTERVAL))
        .http2_keep_alive_interval(KEEPALIVE_INTERVAL)
        .keep_alive_timeout(KEEPALIVE_TIMEOUT)
        .keep_alive_while_idle(true);
    if tls {
        let mut cfg = ClientTlsConfig::new();
        cfg = match &sec.tls.ca {
            Some(ca) => cfg.ca_certificate(Certificate::from_pem(ca)),
            None => cfg.with_webpki_roots(),
        };
        if let Some(d) = &sec.tls.domain {
            cfg = cfg.domain_name(d.clone());
        }
        ep = ep.tls_config(cfg)?;
    }
    Ok(ep)
}

/// Adds the installed token to an outgoing request.
pub fn attach_token<T>(req: &mut Request<T>) {
    if let Some(t) = &current().token {
        // Checked to be a valid header value when the token was set.
        if let Ok(v) = MetadataValue::try_from(format!("Bearer {t}")) {
            req.metadata_mut().insert("authorization", v);
        }
    }
}

/// Equal-time comparison, so the token can't be guessed byte by byte from response times.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Refuses a request without the installed token (the one place servers decide this).
#[allow(clippy::result_large_err)]
pub fn authorize<T>(req: &Request<T>) -> Result<(), Status> {
    let Some(want) = &current().token else {
        return Ok(());
    };
    let got = req
        .metadata()
        .get("authorization")
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "));
    match got {
        Some(t) if same(t.as_bytes(), want.as_bytes()) => Ok(()),
        Some(_) => Err(Status::unauthenticated(
            "wrong token: set WARPZONE_TOKEN to the token this server was started with",
        )),
        None => Err(Status::unauthenticated(
            "this server requires a token: set WARPZONE_TOKEN on the client",
        )),
    }
}

/// Header an evaluator's requests carry its token in.
pub const EVAL_TOKEN_HEADER: &str = "warpzone-eval-token";

/// Whether a request may report evaluation episodes under `sec`: with an evaluator token,
/// only when it carries that token; with only the general token, never (any actor could
/// forge them); without any token (a loopback run), always.
#[allow(clippy::result_large_err)]
pub fn check_evaluation_report(
    sec: &Security,
    metadata: &tonic::metadata::MetadataMap,
) -> Result<(), Status> {
    match (&sec.eval_token, &sec.token) {
        (Some(want), _) => {
            let got = metadata
                .get(EVAL_TOKEN_HEADER)
                .and_then(|v| v.to_str().ok());
            match got {
                Some(t) if same(t.as_bytes(), want.as_bytes()) => Ok(()),
                _ => Err(Status::permission_denied(
                    "evaluation reports need the evaluators' token: set WARPZONE_EVAL_TOKEN on the evaluator to the learner's",
                )),
            }
        }
        (None, Some(_)) => Err(Status::permission_denied(
            "this learner takes no evaluation reports: it has a token but no WARPZONE_EVAL_TOKEN; set the same WARPZONE_EVAL_TOKEN on the learner and its evaluators",
        )),
        (None, None) => Ok(()),
    }
}

/// Server side, as an interceptor: refuses a request without the installed token or one
/// that speaks another protocol version (the one place every server decides both).
#[allow(clippy::result_large_err)]
pub fn check_request(req: Request<()>) -> Result<Request<()>, Status> {
    authorize(&req)?;
    let got = req
        .metadata()
        .get(PROTOCOL_HEADER)
        .and_then(|v| v.to_str().ok())
        .map(|v| v.trim().to_owned());
    match got {
        Some(v) if v.parse::<u32>() == Ok(PROTOCOL_VERSION) => Ok(req),
        Some(v) => Err(Status::failed_precondition(format!(
            "client speaks warpzone protocol {v} but this server speaks {PROTOCOL_VERSION}: run matching warpzone versions"
        ))),
        None => Err(Status::failed_precondition(format!(
            "request lacks the {PROTOCOL_HEADER} header; this server speaks warpzone protocol {PROTOCOL_VERSION}: use a warpzone client of the same version"
        ))),
    }
}

/// Client side, as an interceptor: the protocol header and the installed token on every
/// request.
#[derive(Debug, Clone, Copy, Default)]
pub struct ClientHeaders;

impl Interceptor for ClientHeaders {
    fn call(&mut self, mut req: Request<()>) -> Result<Request<()>, Status> {
        req.metadata_mut()
            .insert(PROTOCOL_HEADER, MetadataValue::from(PROTOCOL_VERSION));
        attach_token(&mut req);
        if let Some(t) = &current().eval_token
            && let Ok(v) = MetadataValue::try_from(t.as_str())
        {
            req.metadata_mut().insert(EVAL_TOKEN_HEADER, v);
        }
        Ok(req)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn vars(pairs: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> {
        let m: HashMap<String, String> = pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        move |k| m.get(k).cloned()
    }

    #[test]
    fn empty_environment_means_no_security() {
        let s = Security::from_vars(vars(&[])).unwrap();
        assert_eq!(s, Security::none());
        assert!(s.token().is_none());
    }

    #[test]
    fn token_is_checked_and_never_printed() {
        let s = Security::from_vars(vars(&[("WARPZONE_TOKEN", "s3cret")])).unwrap();
        assert_eq!(s.token(), Some("s3cret"));
        assert!(!format!("{s:?}").contains("s3cret"));
        assert!(matches!(
            Security::from_vars(vars(&[("WARPZONE_TOKEN", "")])),
            Err(NetError::EmptyToken)
        ));
        assert!(matches!(
            Security::none().with_token("bad\ntoken"),
            Err(NetError::BadToken)
        ));
    }

    #[test]
    fn half_a_server_identity_is_refused_by_name() {
        let e = Security::from_vars(vars(&[("WARPZONE_TLS_CERT", "/x.pem")])).unwrap_err();
        assert!(e.to_string().contains("WARPZONE_TLS_KEY"), "{e}");
        let e = Security::from_vars(vars(&[("WARPZONE_TLS_CA", "/no/such/ca.pem")])).unwrap_err();
        assert!(e.to_string().contains("/no/such/ca.pem"), "{e}");
    }

    #[test]
    fn equal_time_compare() {
        assert!(same(b"abc", b"abc"));
        assert!(!same(b"abc", b"abd"));
        assert!(!same(b"abc", b"abcd"));
        assert!(!same(b"", b"a"));
    }

    fn uri(s: &str) -> tonic::codegen::http::Uri {
        s.parse().unwrap()
    }

    #[test]
    fn servers_fail_closed_on_reachable_addresses() {
        let open = Security::none();
        let token = Security::none().with_token("t").unwrap();
        let any: std::net::SocketAddr = "0.0.0.0:50051".parse().unwrap();
        let lan: std::net::SocketAddr = "10.0.0.5:50051".parse().unwrap();
        let local: std::net::SocketAddr = "127.0.0.1:50051".parse().unwrap();
        let local6: std::net::SocketAddr = "[::1]:50051".parse().unwrap();
        for addr in [any, lan] {
            let e = check_listen(&open, addr).unwrap_err();
            assert!(matches!(e, NetError::OpenWithoutToken { .. }), "{e}");
            assert!(e.to_string().contains("WARPZONE_TOKEN"), "{e}");
            assert!(
                check_listen(&open.clone().insecure(true), addr)
                    .unwrap()
                    .is_some()
            );
            // A token without TLS is served, with a warning about remote clients.
            assert!(check_listen(&token, addr).unwrap().is_some());
        }
        assert_eq!(check_listen(&open, local).unwrap(), None);
        assert_eq!(check_listen(&open, local6).unwrap(), None);
        let tls = token.clone().with_tls(Tls {
            server: Some((b"c".to_vec(), b"k".to_vec())),
            ..Tls::default()
        });
        assert_eq!(check_listen(&tls, any).unwrap(), None);
    }

    #[test]
    fn a_token_never_travels_in_plaintext_to_another_host() {
        let token = Security::none().with_token("t").unwrap();
        for remote in ["http://replay-server:50051", "http://10.0.0.5:1"] {
            let e = check_dial(&token, remote, &uri(remote)).unwrap_err();
            assert!(matches!(e, NetError::TokenInPlaintext { .. }), "{e}");
            assert!(e.to_string().contains("WARPZONE_TLS_CA"), "{e}");
            assert!(
                check_dial(&token.clone().insecure(true), remote, &uri(remote))
                    .unwrap()
                    .is_some()
            );
            assert_eq!(
                check_dial(&Security::none(), remote, &uri(remote)).unwrap(),
                None
            );
        }
        for fine in [
            "https://replay-server:50051",
            "http://127.0.0.1:5",
            "http://localhost:5",
            "http://[::1]:5",
        ] {
            assert_eq!(
                check_dial(&token, fine, &uri(fine)).unwrap(),
                None,
                "{fine}"
            );
        }
    }

    #[test]
    fn the_token_comes_from_a_file_and_insecure_from_its_variable() {
        let dir = std::env::temp_dir().join(format!("wz-token-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("token");
        std::fs::write(&f, "fromfile\n").unwrap();
        let path = f.display().to_string();
        let s = Security::from_vars(vars(&[("WARPZONE_TOKEN_FILE", &path)])).unwrap();
        assert_eq!(s.token(), Some("fromfile"));
        assert!(!s.is_insecure());
        assert!(matches!(
            Security::from_vars(vars(&[
                ("WARPZONE_TOKEN_FILE", &path),
                ("WARPZONE_TOKEN", "x")
            ])),
            Err(NetError::TwoTokens(..))
        ));
        let s = Security::from_vars(vars(&[("WARPZONE_EVAL_TOKEN_FILE", &path)])).unwrap();
        assert!(s.eval_token.as_deref() == Some("fromfile") && s.token.is_none());
        let s = Security::from_vars(vars(&[("WARPZONE_INSECURE", "1")])).unwrap();
        assert!(s.is_insecure());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn only_the_evaluators_token_reports_evaluations() {
        use tonic::metadata::MetadataMap;
        let with = |t: &str| {
            let mut m = MetadataMap::new();
            m.insert(EVAL_TOKEN_HEADER, MetadataValue::try_from(t).unwrap());
            m
        };
        let none = MetadataMap::new();
        assert!(check_evaluation_report(&Security::none(), &none).is_ok());
        let actors_only = Security::none().with_token("t").unwrap();
        let e = check_evaluation_report(&actors_only, &with("t")).unwrap_err();
        assert_eq!(e.code(), tonic::Code::PermissionDenied);
        assert!(e.message().contains("WARPZONE_EVAL_TOKEN"), "{e:?}");
        let both = actors_only.with_eval_token("e").unwrap();
        assert!(check_evaluation_report(&both, &with("e")).is_ok());
        for bad in [with("t"), with("ee"), none] {
            assert_eq!(
                check_evaluation_report(&both, &bad).unwrap_err().code(),
                tonic::Code::PermissionDenied
            );
        }
    }

    #[test]
    fn addresses_get_a_scheme() {
        // Nothing installed in this test binary: plaintext.
        let e = endpoint("127.0.0.1:5").unwrap();
        assert_eq!(e.uri().scheme_str(), Some("http"));
        let e = endpoint("http://[::1]:7").unwrap();
        assert_eq!(e.uri().port_u16(), Some(7));
        assert!(matches!(
            endpoint("http://bad host:1"),
            Err(NetError::Address { .. })
        ));
    }
}
