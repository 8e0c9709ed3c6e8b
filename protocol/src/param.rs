//! Parameter encoding on the wire: PX4's bytewise PARAM_VALUE and 16-character ids.

use mavlink::dialects::common::MavParamType;
use params::ParamKind;

/// MAV_PARAM_TYPE of a table row.
pub fn param_type(kind: ParamKind) -> MavParamType {
    match kind {
        ParamKind::Real32 => MavParamType::MAV_PARAM_TYPE_REAL32,
        ParamKind::Int32 => MavParamType::MAV_PARAM_TYPE_INT32,
    }
}

/// PARAM_VALUE.param_value, PX4's bytewise encoding (PARAM_ENCODE_BYTEWISE): integers
/// travel as their bit pattern in the float field.
pub fn encode_param(kind: ParamKind, value: f64) -> f32 {
    match kind {
        ParamKind::Real32 => value as f32,
        ParamKind::Int32 => f32::from_bits((value as i32) as u32),
    }
}

/// The inverse of [`encode_param`]; the sender's `param_type` decides how to read it.
pub fn decode_param(param_type: MavParamType, raw: f32) -> f64 {
    match param_type {
        MavParamType::MAV_PARAM_TYPE_INT32 => raw.to_bits() as i32 as f64,
        MavParamType::MAV_PARAM_TYPE_UINT32 => raw.to_bits() as f64,
        MavParamType::MAV_PARAM_TYPE_INT16 => raw.to_bits() as i16 as f64,
        MavParamType::MAV_PARAM_TYPE_UINT16 => raw.to_bits() as u16 as f64,
        MavParamType::MAV_PARAM_TYPE_INT8 => raw.to_bits() as i8 as f64,
        MavParamType::MAV_PARAM_TYPE_UINT8 => raw.to_bits() as u8 as f64,
        _ => raw as f64,
    }
}

/// Whether a PARAM_SET of `sent` type may set a parameter of `kind`. A REAL32 parameter
/// takes only REAL32: an integer type is a client's mistake (MAVSDK's `set_param_int` on a
/// float expects WRONG_TYPE, and PX4 refuses it). An INT32 parameter takes INT32, and also
/// REAL32, since pymavlink's `param_set_send` sends every value as REAL32 and scripts rely
/// on it (the value itself must still be whole: the table checks that).
pub fn set_type_ok(kind: ParamKind, sent: MavParamType) -> bool {
    use MavParamType::*;
    match kind {
        ParamKind::Real32 => sent == MAV_PARAM_TYPE_REAL32,
        ParamKind::Int32 => matches!(sent, MAV_PARAM_TYPE_INT32 | MAV_PARAM_TYPE_REAL32),
    }
}

/// `MAV_PARAM_TYPE_REAL32` as `REAL32`, for messages.
pub fn type_name(t: MavParamType) -> String {
    let s = format!("{t:?}");
    s.strip_prefix("MAV_PARAM_TYPE_").unwrap_or(&s).to_string()
}

/// A NUL-padded 16-character param_id.
pub fn param_id(name: &str) -> mavlink::types::CharArray<16> {
    name.into()
}

/// The name in a param_id (up to the first NUL).
pub fn param_name(id: &mavlink::types::CharArray<16>) -> String {
    let bytes: [u8; 16] = (*id).into();
    let end = bytes.iter().position(|b| *b == 0).unwrap_or(16);
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_set_must_carry_a_type_the_parameter_can_take() {
        use MavParamType::*;
        assert!(set_type_ok(ParamKind::Real32, MAV_PARAM_TYPE_REAL32));
        for t in [
            MAV_PARAM_TYPE_INT32,
            MAV_PARAM_TYPE_UINT8,
            MAV_PARAM_TYPE_REAL64,
        ] {
            assert!(!set_type_ok(ParamKind::Real32, t), "{t:?}");
        }
        // INT32, and pymavlink's REAL32.
        assert!(set_type_ok(ParamKind::Int32, MAV_PARAM_TYPE_INT32));
        assert!(set_type_ok(ParamKind::Int32, MAV_PARAM_TYPE_REAL32));
        for t in [
            MAV_PARAM_TYPE_UINT8,
            MAV_PARAM_TYPE_INT16,
            MAV_PARAM_TYPE_UINT32,
        ] {
            assert!(!set_type_ok(ParamKind::Int32, t), "{t:?}");
        }
    }

    #[test]
    fn params_are_bytewise_encoded() {
        let raw = encode_param(ParamKind::Int32, 1.0);
        assert_eq!(raw.to_bits(), 1);
        assert_eq!(decode_param(MavParamType::MAV_PARAM_TYPE_INT32, raw), 1.0);
        assert_eq!(
            decode_param(
                MavParamType::MAV_PARAM_TYPE_REAL32,
                encode_param(ParamKind::Real32, 0.25)
            ),
            0.25
        );
        assert_eq!(param_name(&param_id("ATT_LQR_R")), "ATT_LQR_R");
        assert_eq!(type_name(MavParamType::MAV_PARAM_TYPE_INT32), "INT32");
        assert_eq!(
            param_name(&param_id("SIXTEEN_CHARS_AB")),
            "SIXTEEN_CHARS_AB"
        );
    }
}
