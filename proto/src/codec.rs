//! The protobuf codec every generated service uses (set in `build.rs`): prost messages, with
//! the encode buffer sized to the message before encoding.
//!
//! Why not tonic-prost's codec: it encodes into a buffer that starts at 8 KiB and doubles as
//! it goes, so a 2-3 MB sampled batch is copied through a dozen reallocations and its fresh
//! memory faulted in page by page; on the replay server that was about 5% of a loaded
//! machine's CPU. Reserving `encoded_len()` first makes it one allocation and one copy.
//! (tonic's buffers can only be made by tonic, so every gRPC integration test is this
//! codec's test.)

use std::marker::PhantomData;

use prost::Message;
use tonic::Status;
use tonic::codec::{BufferSettings, Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};

/// Protobuf (prost) codec for `application/grpc+proto`.
#[derive(Debug, Clone, Copy)]
pub struct ProstCodec<T, U> {
    _pd: PhantomData<(T, U)>,
}

impl<T, U> Default for ProstCodec<T, U> {
    fn default() -> Self {
        Self { _pd: PhantomData }
    }
}

impl<T, U> Codec for ProstCodec<T, U>
where
    T: Message + Send + 'static,
    U: Message + Default + Send + 'static,
{
    type Encode = T;
    type Decode = U;
    type Encoder = SizedEncoder<T>;
    type Decoder = PlainDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        SizedEncoder { _pd: PhantomData }
    }

    fn decoder(&mut self) -> Self::Decoder {
        PlainDecoder { _pd: PhantomData }
    }
}

/// Encodes a message into a buffer reserved to its encoded length.
#[derive(Debug, Clone, Copy)]
pub struct SizedEncoder<T> {
    _pd: PhantomData<T>,
}

impl<T: Message> Encoder for SizedEncoder<T> {
    type Item = T;
    type Error = Status;

    fn encode(&mut self, item: T, buf: &mut EncodeBuf<'_>) -> Result<(), Status> {
        buf.reserve(item.encoded_len());
        item.encode(buf)
            .map_err(|e| Status::internal(format!("cannot encode the message: {e}")))
    }

    fn buffer_settings(&self) -> BufferSettings {
        BufferSettings::default()
    }
}

/// Decodes a message (bytes fields become zero-copy slices of the received buffer).
#[derive(Debug, Clone, Copy)]
pub struct PlainDecoder<U> {
    _pd: PhantomData<U>,
}

impl<U: Message + Default> Decoder for PlainDecoder<U> {
    type Item = U;
    type Error = Status;

    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<U>, Status> {
        U::decode(buf)
            .map(Some)
            // INVALID_ARGUMENT, not gRPC's customary INTERNAL: a peer reads INTERNAL as "try
            // again", and a message that does not decode never will.
            .map_err(|e| {
                Status::invalid_argument(format!(
                    "cannot decode the message: {e}; send protobuf of warpzone protocol {}",
                    crate::PROTOCOL_VERSION
                ))
            })
    }

    fn buffer_settings(&self) -> BufferSettings {
        BufferSettings::default()
    }
}
