//! The Sparkplug B payload (Eclipse Sparkplug 3.0, `sparkplug_b.proto`, package
//! `org.eclipse.tahu.protobuf`): the messages this edge node writes and reads, declared with
//! prost's derive rather than generated (no protoc in the build). Field numbers and types are
//! the schema's; the parts the gateway never sends (metadata, property sets, data sets,
//! templates, extensions) are left out, which protobuf allows: a decoder skips fields it does
//! not know, so a command carrying them still decodes.
use prost::Message as _;

/// `Payload`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Payload {
    /// Milliseconds since the Unix epoch (UTC).
    #[prost(uint64, optional, tag = "1")]
    pub timestamp: Option<u64>,
    #[prost(message, repeated, tag = "2")]
    pub metrics: Vec<Metric>,
    /// 0..=255, the edge node's message sequence (not in NDEATH).
    #[prost(uint64, optional, tag = "3")]
    pub seq: Option<u64>,
    #[prost(string, optional, tag = "4")]
    pub uuid: Option<String>,
    #[prost(bytes = "vec", optional, tag = "5")]
    pub body: Option<Vec<u8>>,
}

/// `Payload.Metric`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Metric {
    /// In births (and commands); data messages carry the alias alone.
    #[prost(string, optional, tag = "1")]
    pub name: Option<String>,
    #[prost(uint64, optional, tag = "2")]
    pub alias: Option<u64>,
    #[prost(uint64, optional, tag = "3")]
    pub timestamp: Option<u64>,
    /// A [`DataType`] code; in births (data messages may leave it out).
    #[prost(uint32, optional, tag = "4")]
    pub datatype: Option<u32>,
    #[prost(bool, optional, tag = "5")]
    pub is_historical: Option<bool>,
    #[prost(bool, optional, tag = "6")]
    pub is_transient: Option<bool>,
    #[prost(bool, optional, tag = "7")]
    pub is_null: Option<bool>,
    #[prost(oneof = "Value", tags = "10, 11, 12, 13, 14, 15, 16")]
    pub value: Option<Value>,
}

/// `Payload.Metric.value` (the scalar members).
#[derive(Clone, PartialEq, prost::Oneof)]
pub enum Value {
    /// Int8, Int16, Int32 (two's complement), UInt8, UInt16, UInt32.
    #[prost(uint32, tag = "10")]
    IntValue(u32),
    /// Int64 (two's complement), UInt64, DateTime.
    #[prost(uint64, tag = "11")]
    LongValue(u64),
    #[prost(float, tag = "12")]
    FloatValue(f32),
    #[prost(double, tag = "13")]
    DoubleValue(f64),
    #[prost(bool, tag = "14")]
    BooleanValue(bool),
    /// String, Text, UUID.
    #[prost(string, tag = "15")]
    StringValue(String),
    #[prost(bytes, tag = "16")]
    BytesValue(Vec<u8>),
}

/// The schema's `DataType` codes this edge node uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum DataType {
    Int32 = 3,
    UInt16 = 6,
    UInt32 = 7,
    UInt64 = 8,
    Double = 10,
    Boolean = 11,
    String = 12,
}

impl Payload {
    /// The payload's protobuf encoding.
    pub fn to_bytes(&self) -> Vec<u8> {
        self.encode_to_vec()
    }

    /// Decodes a received payload; a malformed one is an error (never a panic).
    pub fn from_bytes(raw: &[u8]) -> Result<Self, prost::DecodeError> {
        Self::decode(raw)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_payload_round_trips_and_matches_the_schema_encoding() {
        let p = Payload {
            timestamp: Some(1_700_000_000_000),
            metrics: vec![Metric {
                name: Some("bdSeq".into()),
                alias: None,
                datatype: Some(DataType::UInt64 as u32),
                value: Some(Value::LongValue(3)),
                ..Default::default()
            }],
            seq: Some(0),
            ..Default::default()
        };
        let bytes = p.to_bytes();
        // Field 1 (varint), field 2 (length-delimited), field 3 (varint): the schema's tags.
        assert_eq!(bytes[0], 0x08);
        assert!(bytes.contains(&0x12));
        assert_eq!(&bytes[bytes.len() - 2..], &[0x18, 0x00]);
        assert_eq!(Payload::from_bytes(&bytes).unwrap(), p);
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        assert!(Payload::from_bytes(&[0x12, 0xFF, 0xFF, 0xFF]).is_err());
        assert!(Payload::from_bytes(&[0xFF; 16]).is_err());
    }
}
