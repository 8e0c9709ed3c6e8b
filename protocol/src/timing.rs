//! Timeouts and retries of the MAVLink microservices, one table for both ends of the link
//! (the MAVLink service specs; see MAVLINK-NOTES.md). Times are wall-clock µs: the peers
//! run on it at any SITL speed-up.

/// A command unanswered this long is sent again, µs (MAVSDK's 0.5 s, doubled for a slow
/// SITL).
pub const COMMAND_TIMEOUT_US: u64 = 1_000_000;
/// Resends of an unanswered command (after the first send), `confirmation` incremented:
/// six, so a command still gets through a link that loses 30 % each way 99 % of the time
/// (QGC and MAVSDK resend 3 times). The vehicle answers a resend of a command it ran with
/// the first ACK, so a lost ACK does not run it twice.
pub const COMMAND_RETRIES: u32 = 6;
/// How long a command that answered IN_PROGRESS may take before its final result, µs.
pub const COMMAND_IN_PROGRESS_TIMEOUT_US: u64 = 10_000_000;
/// Mission protocol: a request unanswered this long is sent again, µs. The vehicle uses
/// the same figure for its MISSION_REQUEST_INT during an upload.
pub const MISSION_TIMEOUT_US: u64 = 1_500_000;
/// Mission protocol: resends of one request before the transfer is cancelled (eight: an
/// item still crosses a link that loses 30 % each way 99.8 % of the time).
pub const MISSION_RETRIES: u32 = 8;
/// Parameter protocol: PARAM_SET/PARAM_REQUEST_READ timeout, µs, and resends.
pub const PARAM_TIMEOUT_US: u64 = 1_000_000;
pub const PARAM_RETRIES: u32 = 6;
/// Silence after which a parameter download counts the stream as stopped, µs.
pub const PARAM_GAP_WAIT_US: u64 = 500_000;
/// Rounds of gap re-requests in a row that fill no gap before a download gives up (twelve:
/// the last missing index still crosses a link that loses 30 % each way 99.97 % of the
/// time; with five, one CI run lost index 127).
pub const PARAM_GAP_ROUNDS: u32 = 12;
/// Missing indices asked for per round, so a big gap does not flood the link.
pub const PARAM_GAP_BATCH: usize = 16;
/// The ground station's heartbeat period, µs (MAVLink's 1 Hz).
pub const GCS_HEARTBEAT_PERIOD_US: u64 = 1_000_000;
/// No heartbeat this long and a peer counts the link as lost, µs (MAVSDK drops a link after
/// 3 s).
pub const LINK_TIMEOUT_US: u64 = 3_000_000;
