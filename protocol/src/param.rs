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
        assert_eq!(
            param_name(&param_id("SIXTEEN_CHARS_AB")),
            "SIXTEEN_CHARS_AB"
        );
    }
}
