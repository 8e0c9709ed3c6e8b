//! The MAVLink conventions the vehicle (`autopilot`) and its clients (`gcs`, `sim-bridge`)
//! share, in one place so that the two ends cannot drift apart: identity and target checks,
//! PX4 mode encoding, parameter encoding, coordinate frames, missions (items, checks, file formats and
//! MISSION_ITEM_INT conversion), the microservices' timeouts and retries, STATUSTEXT
//! chunking, refusal codes and event ids, the ground station's heartbeat, and the client
//! microservices as pure state machines ([`client`]).
//!
//! Pure: no sockets, no clocks, no flight code. A client needs nothing of the flight stack.

pub mod address;
pub mod calibration;
pub mod client;
pub mod codes;
pub mod frame;
pub mod geo;
pub mod heartbeat;
pub mod ids;
pub mod mission;
pub mod mode;
pub mod param;
pub mod setpoint;
pub mod signing;
pub mod statustext;
pub mod time;
pub mod timing;
pub mod wire;

pub use calibration::{calibration_request, CalFailure, CalKind, CalMessage, CalRequest, Side};
pub use codes::{EventId, EventWriter, KillCause, RefusalReason};
pub use frame::{FrameError, FrameKind};
pub use geo::GeoOrigin;
pub use heartbeat::gcs_heartbeat;
pub use ids::{
    for_gcs, for_vehicle, FORCE_ARM_DISARM, GCS_COMPONENT_ID, GCS_SYSTEM_ID, VEHICLE_COMPONENT_ID,
    VEHICLE_SYSTEM_ID,
};
pub use mission::items::{
    item_from_mavlink, items_to_mission, mission_to_items, ItemRefusal, UNSUPPORTED_COMMAND,
};
pub use mode::{
    base_mode_request, fltmode_request, mode_by_name, mode_name, mode_request, px4,
    request_custom_mode, ModeRequest, MODE_NAMES,
};
pub use param::{decode_param, encode_param, param_id, param_name, param_type, set_type_ok};
pub use statustext::{StatusTextJoiner, StatusTextWriter};
