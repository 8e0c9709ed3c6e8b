//! Sensor calibration over MAVLink, as PX4 does it: MAV_CMD_PREFLIGHT_CALIBRATION picks the
//! calibration (and, with every parameter 0, cancels the one running), and progress goes
//! out as PX4's `[cal]` STATUSTEXT protocol (`src/modules/commander/calibration_messages.h`),
//! which QGroundControl's calibration screens parse. The vehicle builds these texts and the
//! ground station parses them here, so the two cannot drift apart.

use std::fmt;

/// The calibration protocol version PX4 puts in the "started" text; QGC checks it.
pub const CAL_PROTOCOL_VERSION: u8 = 2;

/// Which calibration. One enum and one match per use, so a new kind (ESC range, RC
/// ranges) is one variant and its arms.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CalKind {
    /// Gyro offsets, vehicle still (param1 = 1).
    Gyro,
    /// Magnetometer hard and soft iron over a rotation (param2 = 1).
    Mag,
    /// Accelerometer offsets from six orientations (param5 = 1).
    Accel,
    /// Board level: the IMU's mounting tilt, vehicle level and still (param5 = 2).
    Level,
}

impl CalKind {
    pub const ALL: [CalKind; 4] = [CalKind::Gyro, CalKind::Mag, CalKind::Accel, CalKind::Level];

    /// The name PX4 writes in the `[cal]` texts (and `gcs calibrate NAME` takes).
    pub fn name(self) -> &'static str {
        match self {
            CalKind::Gyro => "gyro",
            CalKind::Mag => "mag",
            CalKind::Accel => "accel",
            CalKind::Level => "level",
        }
    }

    pub fn from_name(name: &str) -> Option<CalKind> {
        CalKind::ALL.into_iter().find(|k| k.name() == name)
    }

    /// MAV_CMD_PREFLIGHT_CALIBRATION's params 1..7 asking for this calibration (PX4's
    /// commander: param1 gyro, param2 mag, param5 1 accel / 2 level; param4 RC and param7
    /// ESC are the RC and ESC set-up's).
    pub fn command_params(self) -> [f32; 7] {
        let mut p = [0.0; 7];
        match self {
            CalKind::Gyro => p[0] = 1.0,
            CalKind::Mag => p[1] = 1.0,
            CalKind::Accel => p[4] = 1.0,
            CalKind::Level => p[4] = 2.0,
        }
        p
    }
}

impl fmt::Display for CalKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// What a MAV_CMD_PREFLIGHT_CALIBRATION asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CalRequest {
    Start(CalKind),
    /// Every parameter 0 (PX4's cancel).
    Cancel,
    /// A calibration this vehicle does not do (baro, airspeed, temperature, ...), or more
    /// than one at once.
    Unsupported,
}

/// Decodes params 1..7; NaN counts as 0 (MAVSDK and pymavlink fill unused ones with NaN).
pub fn calibration_request(p: [f32; 7]) -> CalRequest {
    let v = p.map(|x| if x.is_nan() { 0 } else { x.round() as i32 });
    let asked: Vec<CalKind> = [
        (v[0] == 1).then_some(CalKind::Gyro),
        (v[1] == 1).then_some(CalKind::Mag),
        (v[4] == 1).then_some(CalKind::Accel),
        (v[4] == 2).then_some(CalKind::Level),
    ]
    .into_iter()
    .flatten()
    .collect();
    match asked.as_slice() {
        _ if v == [0; 7] => CalRequest::Cancel,
        [k] if v.iter().filter(|x| **x != 0).count() == 1 => CalRequest::Start(*k),
        _ => CalRequest::Unsupported,
    }
}

/// A face of the vehicle pointing at the ground, PX4's names: "down" is level (body z
/// down), "up" upside down, "front" nose down, "back" tail down, "left" left side down,
/// "right" right side down.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Side {
    Down,
    Up,
    Front,
    Back,
    Left,
    Right,
}

impl Side {
    pub const ALL: [Side; 6] = [
        Side::Down,
        Side::Up,
        Side::Front,
        Side::Back,
        Side::Left,
        Side::Right,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Side::Down => "down",
            Side::Up => "up",
            Side::Front => "front",
            Side::Back => "back",
            Side::Left => "left",
            Side::Right => "right",
        }
    }

    pub fn from_name(name: &str) -> Option<Side> {
        Side::ALL.into_iter().find(|s| s.name() == name)
    }

    /// Index into [`Side::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// The body axis (0 x, 1 y, 2 z) and sign of the specific force at rest on this side
    /// (FRD, level reads (0, 0, −g)): PX4's `detect_orientation`.
    pub fn gravity_axis(self) -> (usize, f64) {
        match self {
            Side::Down => (2, -1.0),
            Side::Up => (2, 1.0),
            Side::Front => (0, -1.0),
            Side::Back => (0, 1.0),
            Side::Left => (1, 1.0),
            Side::Right => (1, -1.0),
        }
    }
}

/// PX4's side order (`detect_orientation_return`: tail down, nose down, left, right, upside
/// down, level), which its "pending" list follows.
pub const PX4_SIDE_ORDER: [Side; 6] = [
    Side::Back,
    Side::Front,
    Side::Left,
    Side::Right,
    Side::Up,
    Side::Down,
];

/// Index of `side` in [`PX4_SIDE_ORDER`].
pub fn px4_side_index(side: Side) -> usize {
    PX4_SIDE_ORDER.iter().position(|s| *s == side).unwrap_or(0)
}

/// PX4's prompt between accelerometer sides (`calibration_routines.cpp`), after the list.
pub const HOLD_STILL_TEXT: &str = "[cal] hold vehicle still on a pending side";

/// `[cal] pending: back front left right up down`: the sides not yet done, `done` indexed
/// by [`PX4_SIDE_ORDER`]. Informational: [`CalMessage::parse`] gives `None` for it.
pub fn pending_text(done: &[bool; 6]) -> String {
    let mut t = String::from("[cal] pending:");
    for (side, _) in PX4_SIDE_ORDER.iter().zip(done).filter(|(_, d)| !**d) {
        t.push(' ');
        t.push_str(side.name());
    }
    t
}

/// One `[cal]` STATUSTEXT.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CalMessage {
    /// `[cal] calibration started: 2 mag`
    Started(CalKind),
    /// `[cal] progress <N>`, 0..=100
    Progress(u8),
    /// `[cal] down orientation detected`
    OrientationDetected(Side),
    /// `[cal] down side done, rotate to a different side`
    SideDone(Side),
    /// `[cal] calibration done: mag`
    Done(CalKind),
    /// `[cal] calibration failed: REASON`
    Failed(String),
    /// `[cal] calibration cancelled`
    Cancelled,
}

pub const CAL_PREFIX: &str = "[cal] ";

impl CalMessage {
    /// The text exactly as PX4 writes it.
    pub fn text(&self) -> String {
        match self {
            CalMessage::Started(k) => {
                format!("[cal] calibration started: {CAL_PROTOCOL_VERSION} {k}")
            }
            CalMessage::Progress(n) => format!("[cal] progress <{n}>"),
            CalMessage::OrientationDetected(s) => {
                format!("[cal] {} orientation detected", s.name())
            }
            CalMessage::SideDone(s) => {
                format!("[cal] {} side done, rotate to a different side", s.name())
            }
            CalMessage::Done(k) => format!("[cal] calibration done: {k}"),
            CalMessage::Failed(why) => format!("[cal] calibration failed: {why}"),
            CalMessage::Cancelled => "[cal] calibration cancelled".to_string(),
        }
    }

    /// Parses a `[cal]` text; `None` for any other text (and for PX4's informational
    /// `[cal]` lines such as "pending: ..." that carry no state).
    pub fn parse(text: &str) -> Option<CalMessage> {
        let rest = text.trim_end_matches('\0').strip_prefix(CAL_PREFIX)?;
        if let Some(r) = rest.strip_prefix("calibration started: ") {
            let (version, kind) = r.split_once(' ')?;
            version.parse::<u8>().ok()?;
            return CalKind::from_name(kind).map(CalMessage::Started);
        }
        if let Some(r) = rest.strip_prefix("progress <") {
            return r
                .strip_suffix('>')?
                .parse::<u8>()
                .ok()
                .map(|n| CalMessage::Progress(n.min(100)));
        }
        if let Some(k) = rest.strip_prefix("calibration done: ") {
            return CalKind::from_name(k).map(CalMessage::Done);
        }
        if let Some(why) = rest.strip_prefix("calibration failed: ") {
            return Some(CalMessage::Failed(why.to_string()));
        }
        if rest == "calibration cancelled" {
            return Some(CalMessage::Cancelled);
        }
        if let Some(s) = rest.strip_suffix(" orientation detected") {
            return Side::from_name(s).map(CalMessage::OrientationDetected);
        }
        if let Some(s) = rest.strip_suffix(" side done, rotate to a different side") {
            return Side::from_name(s).map(CalMessage::SideDone);
        }
        None
    }

    /// The calibration has ended (done, failed or cancelled).
    pub fn is_final(&self) -> bool {
        matches!(
            self,
            CalMessage::Done(_) | CalMessage::Failed(_) | CalMessage::Cancelled
        )
    }
}

/// Why a calibration failed, as a code the vehicle's tick can hold without allocating; the
/// text names the problem (and the numbers that decided it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CalFailure {
    /// Took longer than CAL_TIMEOUT, s.
    Timeout { kind: CalKind, after_s: f64 },
    /// The rotation covered too little of the sphere: filled sectors %, needed %.
    PoorCoverage { coverage_pct: f64, need_pct: f64 },
    /// The fit's RMS residual as % of the field, and the limit.
    BadResidual { residual_pct: f64, max_pct: f64 },
    /// The fitted soft-iron matrix is implausible (an axis scale outside 0.5..2).
    BadFit,
    /// The vehicle moved while it had to stay still.
    Motion(CalKind),
    /// Level: the tilt found is beyond what a mounting error can be, degrees.
    TooTilted { tilt_deg: f64, max_deg: f64 },
    /// A result would be out of its parameter's range.
    OutOfRange(CalKind),
    /// The IMU gave no samples.
    NoSamples(CalKind),
}

impl fmt::Display for CalFailure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            CalFailure::Timeout { kind, after_s } => {
                write!(f, "{kind} timeout after {after_s:.0} s")
            }
            CalFailure::PoorCoverage {
                coverage_pct,
                need_pct,
            } => write!(
                f,
                "mag poor coverage {coverage_pct:.0}% (need {need_pct:.0}%), rotate more"
            ),
            CalFailure::BadResidual {
                residual_pct,
                max_pct,
            } => write!(
                f,
                "mag bad residual {residual_pct:.1}% of field (max {max_pct:.1}%)"
            ),
            CalFailure::BadFit => write!(f, "mag fit implausible (axis scale outside 0.5..2)"),
            CalFailure::Motion(kind) => write!(f, "{kind} motion detected, hold still"),
            CalFailure::TooTilted { tilt_deg, max_deg } => {
                write!(f, "level tilt {tilt_deg:.1} deg over {max_deg:.0} deg")
            }
            CalFailure::OutOfRange(kind) => write!(f, "{kind} result out of range"),
            CalFailure::NoSamples(kind) => write!(f, "{kind} no sensor samples"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn texts_are_px4s_exactly() {
        let cases = [
            (
                CalMessage::Started(CalKind::Mag),
                "[cal] calibration started: 2 mag",
            ),
            (CalMessage::Progress(42), "[cal] progress <42>"),
            (
                CalMessage::OrientationDetected(Side::Down),
                "[cal] down orientation detected",
            ),
            (
                CalMessage::SideDone(Side::Front),
                "[cal] front side done, rotate to a different side",
            ),
            (
                CalMessage::Done(CalKind::Accel),
                "[cal] calibration done: accel",
            ),
            (
                CalMessage::Failed("mag poor coverage 12% (need 85%), rotate more".into()),
                "[cal] calibration failed: mag poor coverage 12% (need 85%), rotate more",
            ),
            (CalMessage::Cancelled, "[cal] calibration cancelled"),
        ];
        for (m, text) in cases {
            assert_eq!(m.text(), text);
            assert_eq!(CalMessage::parse(text), Some(m.clone()), "{text}");
            assert_eq!(
                m.is_final(),
                text.contains("calibration d")
                    || text.contains("failed")
                    || text.contains("cancelled")
            );
        }
        for k in CalKind::ALL {
            assert_eq!(
                CalMessage::parse(&CalMessage::Started(k).text()),
                Some(CalMessage::Started(k))
            );
        }
        for s in Side::ALL {
            assert_eq!(
                CalMessage::parse(&CalMessage::SideDone(s).text()),
                Some(CalMessage::SideDone(s))
            );
        }
    }

    #[test]
    fn the_pending_list_is_px4s_and_carries_no_state() {
        let mut done = [false; 6];
        assert_eq!(
            pending_text(&done),
            "[cal] pending: back front left right up down"
        );
        done[px4_side_index(Side::Down)] = true;
        done[px4_side_index(Side::Front)] = true;
        assert_eq!(pending_text(&done), "[cal] pending: back left right up");
        assert_eq!(CalMessage::parse(&pending_text(&done)), None);
        assert_eq!(CalMessage::parse(HOLD_STILL_TEXT), None);
    }

    #[test]
    fn other_texts_are_not_calibration_messages() {
        for t in [
            "Arming denied: RC switch not at ARM",
            "[cal] pending: back front left right up down",
            "[cal] calibration started: 2 baro",
            "[cal] progress <x>",
            "cal] progress <5>",
        ] {
            assert_eq!(CalMessage::parse(t), None, "{t}");
        }
        // Trailing NULs of a STATUSTEXT buffer are ignored; progress is capped at 100.
        assert_eq!(
            CalMessage::parse("[cal] progress <250>\0\0"),
            Some(CalMessage::Progress(100))
        );
    }

    #[test]
    fn command_encoding_round_trips_and_all_zero_cancels() {
        for k in CalKind::ALL {
            assert_eq!(
                calibration_request(k.command_params()),
                CalRequest::Start(k)
            );
        }
        assert_eq!(calibration_request([0.0; 7]), CalRequest::Cancel);
        assert_eq!(calibration_request([f32::NAN; 7]), CalRequest::Cancel);
        let mut mag = [f32::NAN; 7];
        mag[1] = 1.0;
        assert_eq!(calibration_request(mag), CalRequest::Start(CalKind::Mag));
        // Baro (param3), two at once, quick mag (param2 = 2): not done here.
        assert_eq!(
            calibration_request([0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]),
            CalRequest::Unsupported
        );
        assert_eq!(
            calibration_request([1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            CalRequest::Unsupported
        );
        assert_eq!(
            calibration_request([0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            CalRequest::Unsupported
        );
    }

    #[test]
    fn failures_name_the_problem_and_its_numbers() {
        let t = CalFailure::PoorCoverage {
            coverage_pct: 12.5,
            need_pct: 85.0,
        }
        .to_string();
        assert!(
            t.contains("coverage 12%") || t.contains("coverage 13%"),
            "{t}"
        );
        let t = CalFailure::BadResidual {
            residual_pct: 7.25,
            max_pct: 5.0,
        }
        .to_string();
        assert!(t.contains("residual 7.2%") && t.contains("max 5.0%"), "{t}");
        assert!(CalFailure::Timeout {
            kind: CalKind::Gyro,
            after_s: 60.0
        }
        .to_string()
        .contains("gyro timeout after 60 s"));
    }
}
