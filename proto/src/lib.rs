//! The wire protocol of warpzone: generated gRPC types and service stubs (package
//! `warpzone.v1`), the protocol version header, and the transport security ([`net`]) that
//! every server and client shares.

/// Request header every client sends with [`PROTOCOL_VERSION`].
pub const PROTOCOL_HEADER: &str = "warpzone-protocol";
/// The protocol version this build speaks (2: sampled frames packed in one buffer).
pub const PROTOCOL_VERSION: u32 = 2;

pub mod codec;
pub mod metrics_http;
pub mod net;

// Generated code: not held to the workspace lints.
#[allow(clippy::all, clippy::pedantic, missing_docs)]
pub mod v1 {
    tonic::include_proto!("warpzone.v1");
}
