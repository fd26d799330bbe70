//! The wire encoding, named in one place: JSON through serde, with a JSON Schema per type for
//! MCAP channels. Changing the encoding is a change to this module only.

use schemars::JsonSchema;
use serde::{de::DeserializeOwned, Serialize};

/// Zenoh encoding of every payload.
pub const ENCODING: &str = "application/json";
/// MCAP message encoding of every channel.
pub const MCAP_MESSAGE_ENCODING: &str = "json";
/// MCAP schema encoding of every channel.
pub const MCAP_SCHEMA_ENCODING: &str = "jsonschema";

/// Why a payload could not be encoded or decoded.
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    #[error("cannot encode {type_name}: {source}")]
    Encode {
        type_name: &'static str,
        #[source]
        source: serde_json::Error,
    },
    #[error("cannot decode {type_name} from {len} bytes: {source}")]
    Decode {
        type_name: &'static str,
        len: usize,
        #[source]
        source: serde_json::Error,
    },
}

/// Encodes a message. Non-finite floats cannot be represented and are an error, so a NaN never
/// leaves a sender silently as `null`.
pub fn encode<T: Serialize>(msg: &T) -> Result<Vec<u8>, CodecError> {
    let value = serde_json::to_value(msg).map_err(|source| CodecError::Encode {
        type_name: std::any::type_name::<T>(),
        source,
    })?;
    if has_null_from_float(&value) {
        return Err(CodecError::Encode {
            type_name: std::any::type_name::<T>(),
            source: serde::ser::Error::custom("a floating-point field is not finite"),
        });
    }
    serde_json::to_vec(&value).map_err(|source| CodecError::Encode {
        type_name: std::any::type_name::<T>(),
        source,
    })
}

// serde_json turns NaN and infinities into null; message types have no optional floats, so any
// null in an encoded message comes from one.
fn has_null_from_float(v: &serde_json::Value) -> bool {
    match v {
        serde_json::Value::Null => true,
        serde_json::Value::Array(a) => a.iter().any(has_null_from_float),
        serde_json::Value::Object(o) => o.values().any(has_null_from_float),
        _ => false,
    }
}

/// Decodes a message; any malformed input is an error, never a panic.
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, CodecError> {
    serde_json::from_slice(bytes).map_err(|source| CodecError::Decode {
        type_name: std::any::type_name::<T>(),
        len: bytes.len(),
        source,
    })
}

/// The JSON Schema of a message type, as text for an MCAP schema record.
/// The wire name of a unit enum variant (`"late_plan"` for `LatePlan`); empty for anything else.
pub fn variant_name<T: Serialize>(x: &T) -> String {
    serde_json::to_value(x)
        .ok()
        .and_then(|v| v.as_str().map(str::to_owned))
        .unwrap_or_default()
}

pub fn schema_text<T: JsonSchema>() -> String {
    let schema = schemars::schema_for!(T);
    serde_json::to_string(&schema).unwrap_or_else(|_| "{}".to_owned())
}

/// The schema name used for a message type on MCAP channels (`adrfc.<Type>`).
pub fn schema_name<T>() -> String {
    let full = std::any::type_name::<T>();
    format!("adrfc.{}", full.rsplit("::").next().unwrap_or(full))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ids::{Component, Header, RobotId, Sender, Stamp};
    use crate::msg::{Command, Pose};

    fn header() -> Header {
        Header {
            stamp: Stamp(50_000_000),
            seq: 7,
            sender: Sender {
                system: 1,
                component: Component::Controller,
            },
        }
    }

    #[test]
    fn round_trips_and_rejects_garbage() {
        let p = Pose {
            header: header(),
            robot: RobotId(1),
            frame: 1,
            x: 1.5,
            y: -0.25,
            theta: 3.0,
            quality: 1.0,
        };
        let bytes = encode(&p).unwrap();
        assert_eq!(decode::<Pose>(&bytes).unwrap(), p);
        assert!(decode::<Pose>(b"{\"robot\": 1").is_err());
        assert!(decode::<Pose>(&[0xff, 0x00, 0x12]).is_err());
        assert!(decode::<Command>(&bytes).is_err());
    }

    #[test]
    fn refuses_to_encode_nan() {
        let c = Command {
            header: header(),
            robot: RobotId(2),
            step: 3,
            v: f64::NAN,
            w: 0.0,
            valid_until: Stamp(0),
            session: 0,
        };
        assert!(encode(&c).is_err());
    }

    #[test]
    fn schema_names_the_fields() {
        let s = schema_text::<Command>();
        assert!(s.contains("valid_until") && s.contains("header"), "{s}");
        assert_eq!(schema_name::<Command>(), "adrfc.Command");
    }
}
