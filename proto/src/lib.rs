//! Generated gRPC types and service stubs of warpzone (package `warpzone.v1`).

#![allow(clippy::all, clippy::pedantic, missing_docs)]

/// Request header every client sends with [`PROTOCOL_VERSION`].
pub const PROTOCOL_HEADER: &str = "warpzone-protocol";
/// The protocol version this build speaks.
pub const PROTOCOL_VERSION: u32 = 1;

pub mod v1 {
    tonic::include_proto!("warpzone.v1");
}
