//! CDR payloads with the 4-byte encapsulation header, as DDS sends them and rosbag2 stores them.
//!
//! The header is `00 01 00 00` for little-endian plain CDR (`CDR_LE`) and `00 00 00 00` for big-endian.
//! The options bytes may carry a padding count (Fast CDR v2 does this); readers ignore them.
use byteorder::{BigEndian, LittleEndian};

/// Header of a little-endian plain-CDR payload.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    #[error("CDR payload of {len} bytes is shorter than its 4-byte encapsulation header")]
    TooShort { len: usize },
    #[error("unsupported CDR representation {0:#06x} (only plain CDR, 0x0000 or 0x0001, is used by ROS 2)")]
    Representation(u16),
    #[error("CDR body does not decode as {type_name}: {source}")]
    Decode { type_name: &'static str, source: cdr_encoding::Error },
    #[error("cannot encode {type_name} as CDR: {source}")]
    Encode { type_name: &'static str, source: cdr_encoding::Error },
}

/// Serialises a message as little-endian CDR, header included.
pub fn encode<M: crate::RosMessage>(msg: &M) -> Result<Vec<u8>, CdrError> {
    let mut out = CDR_LE_HEADER.to_vec();
    let body = cdr_encoding::to_vec::<M, LittleEndian>(msg)
        .map_err(|source| CdrError::Encode { type_name: M::TYPE_NAME, source })?;
    out.extend_from_slice(&body);
    Ok(out)
}

/// Deserialises a CDR payload that starts with its encapsulation header, in either byte order.
pub fn decode<M: crate::RosMessage>(payload: &[u8]) -> Result<M, CdrError> {
    if payload.len() < 4 {
        return Err(CdrError::TooShort { len: payload.len() });
    }
    let representation = u16::from_be_bytes([payload[0], payload[1]]);
    let body = &payload[4..];
    let decoded = match representation {
        0x0001 => cdr_encoding::from_bytes::<M, LittleEndian>(body),
        0x0000 => cdr_encoding::from_bytes::<M, BigEndian>(body),
        other => return Err(CdrError::Representation(other)),
    };
    decoded.map(|(msg, _consumed)| msg).map_err(|source| CdrError::Decode { type_name: M::TYPE_NAME, source })
}
