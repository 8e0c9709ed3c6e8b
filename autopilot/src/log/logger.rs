//! The control thread's side of the flight log: once per tick it encodes the topics into
//! a stack buffer and pushes them into the preallocated ring in one piece (nothing
//! allocates, nothing waits). A full ring loses that tick and the next successful push
//! starts with a ULog DROPOUT saying for how long. Topic and field names follow PX4's
//! uORB messages where the idea is the same, so Flight Review and PlotJuggler find them.

use super::ring::{self, Consumer, Producer};
use super::ulog::{self, Enc, ParamValue};
use super::writer::{Writer, WriterCmd, WriterShared};
use crate::flight::{FlightCore, Mode, Telemetry};
use crate::hal::Health;
use crate::types::Sensors;
use params::{ParamKind, TABLE};
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::mpsc::SyncSender;
use std::sync::Arc;

/// The topics, in message-id order. PX4 names and fields where PX4 has the topic; ours
/// (`control_wrench`, `lqr_status`, `loop_timing`) carry units in their field names.
pub const TOPICS: &[(&str, &str)] = &[
    ("sensor_combined", "uint64_t timestamp;float[3] gyro_rad;uint32_t gyro_integral_dt;int32_t accelerometer_timestamp_relative;float[3] accelerometer_m_s2;uint32_t accelerometer_integral_dt;uint8_t accelerometer_clipping;uint8_t gyro_clipping;uint8_t accel_calibration_count;uint8_t gyro_calibration_count;"),
    ("vehicle_attitude", "uint64_t timestamp;uint64_t timestamp_sample;float[4] q;float[4] delta_q_reset;uint8_t quat_reset_counter;"),
    ("vehicle_angular_velocity", "uint64_t timestamp;uint64_t timestamp_sample;float[3] xyz;"),
    ("vehicle_attitude_setpoint", "uint64_t timestamp;float roll_body;float pitch_body;float yaw_body;float[4] q_d;float[3] thrust_body;"),
    ("actuator_outputs", "uint64_t timestamp;uint32_t noutputs;float[16] output;"),
    ("control_wrench", "uint64_t timestamp;float thrust_n;float[3] torque_n_m;float thrust_scale;bool saturated;"),
    ("loop_timing", "uint64_t timestamp;uint32_t work_us_max;uint32_t late_us_max;uint32_t ticks;"),
    ("vehicle_local_position", "uint64_t timestamp;uint64_t timestamp_sample;bool xy_valid;bool z_valid;bool v_xy_valid;bool v_z_valid;float x;float y;float z;float vx;float vy;float vz;float heading;float dist_bottom;bool dist_bottom_valid;"),
    ("vehicle_local_position_setpoint", "uint64_t timestamp;float x;float y;float z;float vx;float vy;float vz;float[3] acceleration;float yaw;"),
    ("estimator_sensor_bias", "uint64_t timestamp;uint64_t timestamp_sample;float[3] gyro_bias;bool gyro_bias_valid;"),
    ("estimator_innovations", "uint64_t timestamp;uint64_t timestamp_sample;float[2] gps_hvel;float gps_vvel;float[2] gps_hpos;float gps_vpos;float hagl;"),
    ("lqr_status", "uint64_t timestamp;float[28] att_gain;float att_gain_age_s;uint64_t att_solve_failures;uint64_t att_stale_ticks;"),
    ("input_rc", "uint64_t timestamp;uint64_t timestamp_last_signal;uint32_t channel_count;bool rc_failsafe;bool rc_lost;uint16_t[18] values;"),
    ("vehicle_status", "uint64_t timestamp;uint64_t armed_time;uint8_t nav_state;uint8_t arming_state;bool failsafe;bool gcs_connection_lost;bool landed;uint8_t kill_reason;uint32_t hal_health_flags;"),
    ("logger_status", "uint64_t timestamp;float total_written_kb;uint32_t dropouts;uint32_t buffer_used_bytes;uint32_t buffer_size_bytes;"),
    // The LQR's body-rate reference: the setpoint's heading rate, ψ̇ between two ticks of
    // q_ref, in the body axes of q_ref (as FlightCore feeds it forward).
    ("vehicle_rates_setpoint", "uint64_t timestamp;float roll;float pitch;float yaw;float[3] thrust_body;"),
    // PX4's battery_status names; PX4's internal_resistance_estimate is per cell.
    ("battery_status", "uint64_t timestamp;bool connected;float voltage_v;float current_a;float discharged_mah;float remaining;float temperature;float internal_resistance_estimate;float ocv_estimate;uint16_t capacity;uint8_t cell_count;uint8_t source;uint8_t warning;"),
];

const SENSOR_COMBINED: u16 = 0;
const VEHICLE_ATTITUDE: u16 = 1;
const ANGULAR_VELOCITY: u16 = 2;
const ATTITUDE_SETPOINT: u16 = 3;
const ACTUATOR_OUTPUTS: u16 = 4;
const CONTROL_WRENCH: u16 = 5;
const LOOP_TIMING: u16 = 6;
const LOCAL_POSITION: u16 = 7;
const LOCAL_POSITION_SETPOINT: u16 = 8;
const SENSOR_BIAS: u16 = 9;
const INNOVATIONS: u16 = 10;
const LQR_STATUS: u16 = 11;
const INPUT_RC: u16 = 12;
const VEHICLE_STATUS: u16 = 13;
const LOGGER_STATUS: u16 = 14;
const RATES_SETPOINT: u16 = 15;
const BATTERY_STATUS: u16 = 16;

/// PX4's vehicle_status.nav_state for our modes (on the ground PX4 reports AUTO_LOITER).
pub fn nav_state(mode: Mode) -> u8 {
    match mode {
        Mode::Idle | Mode::Hold => 4,
        Mode::Mission => 3,
        Mode::Takeoff => 17,
        Mode::Land => 18,
        Mode::Offboard => 14,
        Mode::Rtl => 5,
        Mode::Stabilized => 15,
        Mode::Altitude => 1,
        Mode::Position => 2,
    }
}

/// Slow topics (position, estimator, LQR, RC) go out at this fraction of SDLOG_RATE.
const SLOW_DIVIDER: u64 = 4;
/// vehicle_status and logger_status, at least this often, µs.
const STATUS_PERIOD_US: u64 = 1_000_000;
/// Parameters compared per tick for in-flight changes (the whole table in ~30 ticks).
const PARAMS_PER_TICK: usize = 4;
/// Bytes a tick's messages may take.
const TICK_BUF: usize = 2048;
/// The ring: ~4 s of every-tick logging at 1 kHz, ~100 s at the default rate.
pub const RING_BYTES: usize = 4 << 20;
/// STATUSTEXT waiting to be logged, bytes.
const TEXT_RING_BYTES: usize = 8 << 10;

/// The logger's settings from the command line (the rest are parameters).
#[derive(Clone, Debug)]
pub struct LogConfig {
    /// Where logs go (`--log-dir`).
    pub dir: PathBuf,
    /// ULog `ver_hw`: "SITL" or the board.
    pub hardware: &'static str,
    pub ring_bytes: usize,
}

/// STATUSTEXT as it is sent, for the log (held by the link's services, same thread).
pub struct TextTap {
    ring: Producer,
}

impl TextTap {
    /// Queues one text with its MAV_SEVERITY; a full queue drops it.
    pub fn push(&mut self, severity: u8, text: &str) {
        let bytes = &text.as_bytes()[..text.len().min(200)];
        let mut buf = [0u8; 203];
        buf[0] = severity;
        buf[1..3].copy_from_slice(&(bytes.len() as u16).to_le_bytes());
        buf[3..3 + bytes.len()].copy_from_slice(bytes);
        self.ring.push(&buf[..3 + bytes.len()]);
    }
}

/// The logger's end of the STATUSTEXT queue.
pub struct TextSource {
    ring: Consumer,
}

/// Free ring bytes, beyond the record, before logging resumes after a dropout.
const RESUME_HEADROOM_BYTES: usize = 1024;

/// The STATUSTEXT queue between the link's services and the logger (same thread; the
/// queue keeps them apart so each owns its end).
pub fn text_channel() -> (TextTap, TextSource) {
    let (p, c) = ring::ring(TEXT_RING_BYTES);
    (TextTap { ring: p }, TextSource { ring: c })
}

/// What the logger needs that the link side makes before the flight loop starts.
pub struct LogSetup {
    pub config: LogConfig,
    pub text: TextSource,
    /// Shared with log download (which must not erase the file being written).
    pub shared: Arc<WriterShared>,
    pub warn: Box<dyn Fn(&str) + Send>,
}

/// [`FlightLogger::detached`]: the logger and the ring's far end.
#[doc(hidden)]
pub struct Detached {
    pub logger: FlightLogger,
    pub ring: Consumer,
    _cmds: std::sync::mpsc::Receiver<WriterCmd>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum State {
    Off,
    Logging,
}

/// Innovations (measurement minus the estimate predicted from the last tick), NaN for
/// what was not measured since the last record.
#[derive(Clone, Copy, Debug)]
struct Innovations {
    timestamp_sample: u64,
    hpos_m: [f32; 2],
    vpos_m: f32,
    hvel_m_s: [f32; 2],
    vvel_m_s: f32,
    hagl_m: f32,
}

impl Innovations {
    const NONE: Innovations = Innovations {
        timestamp_sample: 0,
        hpos_m: [f32::NAN; 2],
        vpos_m: f32::NAN,
        hvel_m_s: [f32::NAN; 2],
        vvel_m_s: f32::NAN,
        hagl_m: f32::NAN,
    };
    fn any(&self) -> bool {
        self.timestamp_sample != 0
    }
}

/// What the loop knew this tick besides the core.
pub struct TickInput<'a> {
    pub now_us: u64,
    pub sensors: &'a Sensors,
    /// The telemetry before this tick's step (the prediction innovations compare with).
    pub prior: &'a Telemetry,
    /// The pulses written, µs.
    pub motor_pw_us: [f64; 4],
    pub health: Health,
}

pub struct FlightLogger {
    ring: Producer,
    cmds: SyncSender<WriterCmd>,
    writer: Option<std::thread::JoinHandle<()>>,
    pub shared: Arc<WriterShared>,
    text: Consumer,
    hardware: &'static str,
    state: State,
    /// SDLOG_MODE: -1 off, 0 from arming to disarming, 1 from boot.
    mode: i32,
    fast_period_us: u64,
    next_fast_us: u64,
    fast_records: u64,
    next_status_us: u64,
    /// Since when ticks have been lost to a full ring.
    dropout_since_us: Option<u64>,
    /// Dropout episodes since start.
    pub dropouts: u64,
    /// Parameter values as last logged, in table order.
    params: Vec<f64>,
    param_cursor: usize,
    last_imu_us: Option<u64>,
    last_rc_us: Option<u64>,
    armed_since_us: u64,
    innovations: Innovations,
    last_status: Option<(bool, Mode, bool, bool, u32)>,
    work_us_max: u32,
    late_us_max: u32,
    timed_ticks: u32,
}

impl FlightLogger {
    /// Starts the writer thread. The setup's `warn` gets the writer's disk warnings (on
    /// the writer thread: send them as STATUSTEXT from there).
    pub fn start(setup: LogSetup, core: &FlightCore) -> Self {
        let LogSetup {
            config,
            text,
            shared,
            warn,
        } = setup;
        let (producer, consumer) = ring::ring(config.ring_bytes);
        let (cmds, rx) = std::sync::mpsc::sync_channel(16);
        shared.max_bytes.store(
            max_bytes(core.params().get(params::Param::SDLOG_MAX_MB)),
            Ordering::Relaxed,
        );
        let writer = Writer::new(config.dir.clone(), shared.clone(), warn);
        let handle = std::thread::Builder::new()
            .name("log-writer".into())
            .spawn(move || writer.run(consumer, rx))
            .expect("spawn the log writer");
        Self::with_parts(
            producer,
            cmds,
            Some(handle),
            shared,
            text,
            config.hardware,
            core,
        )
    }

    /// A logger without a writer thread whose ring the caller drains (benchmarks).
    #[doc(hidden)]
    pub fn detached(core: &FlightCore, ring_bytes: usize) -> Detached {
        let (producer, ring) = ring::ring(ring_bytes);
        let (tx, cmds) = std::sync::mpsc::sync_channel(1 << 20);
        let (_, text) = text_channel();
        let shared = Arc::new(WriterShared::new(u64::MAX));
        Detached {
            logger: Self::with_parts(producer, tx, None, shared, text, "BENCH", core),
            ring,
            _cmds: cmds,
        }
    }

    /// A logger on a given ring and command queue (tests drain them by hand).
    fn with_parts(
        producer: Producer,
        cmds: SyncSender<WriterCmd>,
        writer: Option<std::thread::JoinHandle<()>>,
        shared: Arc<WriterShared>,
        text: TextSource,
        hardware: &'static str,
        core: &FlightCore,
    ) -> Self {
        let p = core.params();
        FlightLogger {
            ring: producer,
            cmds,
            writer,
            shared,
            text: text.ring,
            hardware,
            state: State::Off,
            mode: p.get(params::Param::SDLOG_MODE) as i32,
            fast_period_us: fast_period_us(p.get(params::Param::SDLOG_RATE)),
            next_fast_us: 0,
            fast_records: 0,
            next_status_us: 0,
            dropout_since_us: None,
            dropouts: 0,
            params: (0..TABLE.len())
                .map(|i| p.get_index(i).map_or(f64::NAN, |(_, v)| v))
                .collect(),
            param_cursor: 0,
            last_imu_us: None,
            last_rc_us: None,
            armed_since_us: 0,
            innovations: Innovations::NONE,
            last_status: None,
            work_us_max: 0,
            late_us_max: 0,
            timed_ticks: 0,
        }
    }

    pub fn is_logging(&self) -> bool {
        self.state == State::Logging
    }

    /// One tick's time, from the loop (logged with the next record).
    pub fn record_loop_time(&mut self, work_us: u32, late_us: u32) {
        self.work_us_max = self.work_us_max.max(work_us);
        self.late_us_max = self.late_us_max.max(late_us);
        self.timed_ticks = self.timed_ticks.saturating_add(1);
    }

    /// After the step: starts or stops the log as SDLOG_MODE says, then records the tick.
    pub fn record(&mut self, core: &FlightCore, input: &TickInput<'_>) {
        let tel = core.telemetry();
        let now = input.now_us;
        self.own_params(core.params());
        self.track_params(core);
        if tel.armed && !input.prior.armed {
            self.armed_since_us = now;
        }
        let want = match self.mode {
            1 => true,
            0 => tel.armed,
            _ => false,
        };
        if want && self.state == State::Off {
            self.begin(core, now);
        }
        if self.state == State::Logging {
            self.innovate(input);
            self.tick(core, input);
        } else {
            self.drain_text(0, &mut [0u8; 0]);
        }
        if !want && self.state == State::Logging {
            self.end();
        }
        if let Some(t) = input.sensors.imu.as_ref().map(|_| now) {
            self.last_imu_us = Some(t);
        }
        if input.sensors.rc.is_some() {
            self.last_rc_us = Some(now);
        }
    }

    /// Header, definitions, every parameter and the subscriptions, then data follows.
    fn begin(&mut self, core: &FlightCore, now_us: u64) {
        let at = self.ring.position();
        if self.cmds.try_send(WriterCmd::Open { at }).is_err() {
            return; // The writer is behind on commands: try again next tick.
        }
        self.state = State::Logging;
        self.next_fast_us = now_us;
        self.fast_records = 0;
        self.next_status_us = now_us;
        self.last_status = None;
        self.dropout_since_us = None;
        let mut buf = [0u8; 512];
        let mut ok = self.ring.push(&ulog::file_header(now_us));
        let mut put = |ring: &mut Producer, r: Result<usize, ulog::TooLong>, buf: &[u8]| {
            if let Ok(n) = r {
                ok &= ring.push(&buf[..n]);
            }
        };
        let r = ulog::flag_bits(&mut buf);
        put(&mut self.ring, r, &buf);
        for (name, fields) in TOPICS {
            let mut def = [0u8; 512];
            let mut e = Enc::new(&mut def);
            e.bytes(name.as_bytes()).u8(b':').bytes(fields.as_bytes());
            let n = e.len();
            let text = std::str::from_utf8(&def[..n]).unwrap_or("");
            let r = ulog::format(&mut buf, text);
            put(&mut self.ring, r, &buf);
        }
        let infos: [(&str, &str); 4] = [
            ("sys_name", "quadpilot"),
            ("ver_hw", self.hardware),
            ("ver_sw", env!("CARGO_PKG_VERSION")),
            ("sys_toolchain", "rustc"),
        ];
        for (k, v) in infos {
            let r = ulog::info_str(&mut buf, k, v);
            put(&mut self.ring, r, &buf);
        }
        let r = ulog::info_u32(&mut buf, "ver_sw_release", sw_release());
        put(&mut self.ring, r, &buf);
        let p = core.params();
        for i in 0..TABLE.len() {
            if let Some((def, v)) = p.get_index(i) {
                let r = ulog::parameter(&mut buf, def.name, param_value(def.kind, v));
                put(&mut self.ring, r, &buf);
                let r = ulog::parameter_default(
                    &mut buf,
                    def.name,
                    param_value(def.kind, def.default),
                    1,
                );
                put(&mut self.ring, r, &buf);
                self.params[i] = v;
            }
        }
        for (id, (name, _)) in TOPICS.iter().enumerate() {
            let r = ulog::add_logged(&mut buf, 0, id as u16, name);
            put(&mut self.ring, r, &buf);
        }
        if !ok {
            // The definitions did not fit: the file would be unreadable. Count it and
            // start again once the writer has caught up.
            self.dropouts += 1;
            self.end();
        }
    }

    fn end(&mut self) {
        let at = self.ring.position();
        // A full command queue cannot happen: at most one Open and one Close per session
        // are in flight, and the queue holds 16.
        let _ = self.cmds.try_send(WriterCmd::Close { at });
        self.state = State::Off;
    }

    /// The logger's own parameters, read every tick: a change just before arming must
    /// apply to the flight it precedes, not wait for the sweep of `track_params`.
    fn own_params(&mut self, p: &params::ParamSet) {
        self.mode = p.get(params::Param::SDLOG_MODE) as i32;
        self.fast_period_us = fast_period_us(p.get(params::Param::SDLOG_RATE));
        let max = max_bytes(p.get(params::Param::SDLOG_MAX_MB));
        if self.shared.max_bytes.load(Ordering::Relaxed) != max {
            self.shared.max_bytes.store(max, Ordering::Relaxed);
        }
    }

    /// Logs in-flight parameter changes; a few parameters per tick.
    fn track_params(&mut self, core: &FlightCore) {
        let p = core.params();
        for _ in 0..PARAMS_PER_TICK.min(self.params.len()) {
            let i = self.param_cursor;
            self.param_cursor = (self.param_cursor + 1) % self.params.len();
            let Some((def, v)) = p.get_index(i) else {
                continue;
            };
            if v == self.params[i] {
                continue;
            }
            if self.state == State::Logging {
                let mut buf = [0u8; 128];
                if let Ok(n) = ulog::parameter(&mut buf, def.name, param_value(def.kind, v)) {
                    if !self.push_with_dropout(&buf[..n], core.telemetry().time_us) {
                        continue; // Logged on a later sweep.
                    }
                }
            }
            self.params[i] = v;
        }
    }

    /// Pushes `bytes`, preceded by a DROPOUT if ticks were lost since the last push (once
    /// RESUME_HEADROOM_BYTES more than that is free).
    fn push_with_dropout(&mut self, bytes: &[u8], now_us: u64) -> bool {
        if let Some(since) = self.dropout_since_us {
            let mut d = [0u8; 8];
            let n = ulog::dropout(&mut d, now_us.saturating_sub(since).div_ceil(1000)).unwrap_or(0);
            // Resume with some room to spare: a small record squeezed into the last bytes
            // would end the episode only for the next tick to start another.
            if self.ring.free() < n + bytes.len() + RESUME_HEADROOM_BYTES {
                return false;
            }
            self.ring.push(&d[..n]);
            self.dropout_since_us = None;
        }
        if self.ring.push(bytes) {
            true
        } else {
            if self.dropout_since_us.is_none() {
                self.dropout_since_us = Some(now_us);
                self.dropouts += 1;
            }
            false
        }
    }

    fn innovate(&mut self, input: &TickInput<'_>) {
        let prior = input.prior;
        let dt_s = input.now_us.saturating_sub(prior.time_us) as f64 * 1e-6;
        let s = input.sensors;
        if let Some(fix) = &s.position {
            let pred = prior.pos_ned_m + prior.vel_ned_m_s * dt_s;
            let dp = fix.pos_ned_m - pred;
            let dv = fix.vel_ned_m_s - prior.vel_ned_m_s;
            self.innovations.hpos_m = [dp.x as f32, dp.y as f32];
            self.innovations.vpos_m = dp.z as f32;
            self.innovations.hvel_m_s = [dv.x as f32, dv.y as f32];
            self.innovations.vvel_m_s = dv.z as f32;
            self.innovations.timestamp_sample = input.now_us;
        }
        if let Some(range_m) = s.lidar_range_m {
            // The range finder looks along body z: its vertical share is R(q)[2][2].
            let q = prior.attitude.quaternion();
            let cos_tilt = 1.0 - 2.0 * (q.i * q.i + q.j * q.j);
            let pred = prior.alt_m - prior.vel_ned_m_s.z * dt_s;
            self.innovations.hagl_m = (range_m * cos_tilt - pred) as f32;
            self.innovations.timestamp_sample = input.now_us;
        }
    }

    fn tick(&mut self, core: &FlightCore, input: &TickInput<'_>) {
        let now = input.now_us;
        let mut buf = [0u8; TICK_BUF];
        let mut len = 0usize;
        let fast = now >= self.next_fast_us;
        // Every SLOW_DIVIDER-th fast record, so SDLOG_RATE 0 divides the tick rate too.
        let slow = fast && self.fast_records.is_multiple_of(SLOW_DIVIDER);
        let tel = core.telemetry();
        if fast {
            self.next_fast_us = self
                .next_fast_us
                .max(now.saturating_sub(self.fast_period_us))
                + self.fast_period_us;
            len += self.fast_topics(&mut buf[len..], core, input);
        }
        if fast {
            self.fast_records += 1;
        }
        if slow {
            len += self.slow_topics(&mut buf[len..], core, input);
        }
        let status = (
            tel.armed,
            tel.mode,
            core.gcs_failsafe(),
            tel.landed,
            input.health.flags,
        );
        if now >= self.next_status_us || self.last_status != Some(status) {
            self.next_status_us = now + STATUS_PERIOD_US;
            self.last_status = Some(status);
            len += self.status_topics(&mut buf[len..], core, input);
        }
        len += self.drain_text(now, &mut buf[len..]);
        if len > 0 && self.push_with_dropout(&buf[..len], now) && fast {
            self.work_us_max = 0;
            self.late_us_max = 0;
            self.timed_ticks = 0;
        }
    }

    fn fast_topics(&self, buf: &mut [u8], core: &FlightCore, input: &TickInput<'_>) -> usize {
        let now = input.now_us;
        let tel = core.telemetry();
        let mut e = Enc::new(buf);
        if let Some(imu) = &input.sensors.imu {
            let dt = self.last_imu_us.map_or(0, |t| now.saturating_sub(t)) as u32;
            let at = e.begin(ulog::kind::DATA);
            e.u16(SENSOR_COMBINED)
                .u64(now)
                .f32s(&v3(&imu.gyro_rad_s))
                .u32(dt)
                .i32(0)
                .f32s(&v3(&imu.accel_m_s2))
                .u32(dt)
                .u8(0)
                .u8(0)
                .u8(0)
                .u8(0);
            e.end_msg(at);
        }
        let q = tel.attitude.quaternion();
        let at = e.begin(ulog::kind::DATA);
        e.u16(VEHICLE_ATTITUDE)
            .u64(now)
            .u64(now)
            .f32s(&[q.w as f32, q.i as f32, q.j as f32, q.k as f32])
            .f32s(&[0.0; 4])
            .u8(0);
        e.end_msg(at);
        let at = e.begin(ulog::kind::DATA);
        e.u16(ANGULAR_VELOCITY)
            .u64(now)
            .u64(now)
            .f32s(&v3(&tel.rate_rad_s));
        e.end_msg(at);
        let (roll, pitch, yaw) = tel.q_ref.euler_angles();
        let qr = tel.q_ref.quaternion();
        let max_thrust_n = core.vehicle().max_total_thrust_n();
        let at = e.begin(ulog::kind::DATA);
        e.u16(ATTITUDE_SETPOINT)
            .u64(now)
            .f32(roll as f32)
            .f32(pitch as f32)
            .f32(yaw as f32)
            .f32s(&[qr.w as f32, qr.i as f32, qr.j as f32, qr.k as f32])
            .f32s(&[0.0, 0.0, (-tel.thrust_n / max_thrust_n) as f32]);
        e.end_msg(at);
        let dt_s = now.saturating_sub(input.prior.time_us) as f64 * 1e-6;
        let d_yaw = wrap_pi(yaw - input.prior.q_ref.euler_angles().2);
        let yaw_rate = if dt_s > 0.0 { d_yaw / dt_s } else { 0.0 };
        let rate_ref = tel.q_ref.inverse() * nalgebra::Vector3::new(0.0, 0.0, yaw_rate);
        let at = e.begin(ulog::kind::DATA);
        e.u16(RATES_SETPOINT).u64(now).f32s(&v3(&rate_ref)).f32s(&[
            0.0,
            0.0,
            (-tel.thrust_n / max_thrust_n) as f32,
        ]);
        e.end_msg(at);
        let mut out = [0f32; 16];
        for (o, pw) in out.iter_mut().zip(input.motor_pw_us) {
            *o = pw as f32;
        }
        let at = e.begin(ulog::kind::DATA);
        e.u16(ACTUATOR_OUTPUTS).u64(now).u32(4).f32s(&out);
        e.end_msg(at);
        let at = e.begin(ulog::kind::DATA);
        e.u16(CONTROL_WRENCH)
            .u64(now)
            .f32(tel.thrust_n as f32)
            .f32s(&v3(&tel.torque_n_m))
            .f32(tel.thrust_scale as f32)
            .bool(tel.mixer_saturated);
        e.end_msg(at);
        let at = e.begin(ulog::kind::DATA);
        e.u16(LOOP_TIMING)
            .u64(now)
            .u32(self.work_us_max)
            .u32(self.late_us_max)
            .u32(self.timed_ticks);
        e.end_msg(at);
        e.finish().unwrap_or(0)
    }

    fn slow_topics(&mut self, buf: &mut [u8], core: &FlightCore, input: &TickInput<'_>) -> usize {
        let now = input.now_us;
        let tel = core.telemetry();
        let valid = core.position_valid();
        let mut e = Enc::new(buf);
        let at = e.begin(ulog::kind::DATA);
        let (p, v) = (&tel.pos_ned_m, &tel.vel_ned_m_s);
        e.u16(LOCAL_POSITION)
            .u64(now)
            .u64(now)
            .bool(valid)
            .bool(true)
            .bool(valid)
            .bool(true)
            .f32(p.x as f32)
            .f32(p.y as f32)
            .f32(p.z as f32)
            .f32(v.x as f32)
            .f32(v.y as f32)
            .f32(v.z as f32)
            .f32(tel.attitude.euler_angles().2 as f32)
            .f32(tel.alt_m as f32)
            .bool(input.health.flags & Health::LIDAR_LOST == 0);
        e.end_msg(at);
        let t = &tel.target;
        let at = e.begin(ulog::kind::DATA);
        e.u16(LOCAL_POSITION_SETPOINT)
            .u64(now)
            .f32s(&v3(&t.pos_ned_m))
            .f32s(&v3(&t.vel_ned_m_s))
            .f32s(&v3(&t.acc_ned_m_s2))
            .f32(t.yaw_rad as f32);
        e.end_msg(at);
        let at = e.begin(ulog::kind::DATA);
        e.u16(SENSOR_BIAS)
            .u64(now)
            .u64(now)
            .f32s(&v3(&tel.gyro_bias_rad_s))
            .bool(tel.estimator_converged);
        e.end_msg(at);
        if self.innovations.any() {
            let i = self.innovations;
            let at = e.begin(ulog::kind::DATA);
            e.u16(INNOVATIONS)
                .u64(now)
                .u64(i.timestamp_sample)
                .f32s(&i.hvel_m_s)
                .f32(i.vvel_m_s)
                .f32s(&i.hpos_m)
                .f32(i.vpos_m)
                .f32(i.hagl_m);
            e.end_msg(at);
            self.innovations = Innovations::NONE;
        }
        let att = core.attitude_controller();
        let at = e.begin(ulog::kind::DATA);
        e.u16(LQR_STATUS).u64(now);
        let k = att.gain();
        for r in 0..k.nrows() {
            for c in 0..k.ncols() {
                e.f32(k[(r, c)] as f32);
            }
        }
        e.f32(tel.att_gain_age_s as f32)
            .u64(tel.att_solve_failures)
            .u64(att.stale_ticks());
        e.end_msg(at);
        if let (Some(rc), Some(last)) = (
            core.last_rc(),
            self.last_rc_us.or(input.sensors.rc.map(|_| now)),
        ) {
            let mut values = [0u16; 18];
            let n = rc.channels_us.len();
            values[..n].copy_from_slice(&rc.channels_us);
            let count = rc.channels_us.iter().filter(|w| **w != 0).count() as u32;
            let lost = input.health.flags & Health::RC_LOST != 0;
            let at = e.begin(ulog::kind::DATA);
            e.u16(INPUT_RC)
                .u64(now)
                .u64(last)
                .u32(count)
                .bool(lost)
                .bool(lost);
            for v in values {
                e.u16(v);
            }
            e.end_msg(at);
        }
        if let Some(b) = core.battery() {
            let p = core.params();
            let cells = p.get(params::Param::BAT_N_CELLS).max(1.0);
            let capacity = p.get(params::Param::BAT_CAPACITY).max(0.0) as u16;
            let at = e.begin(ulog::kind::DATA);
            e.u16(BATTERY_STATUS)
                .u64(now)
                .bool(true)
                .f32(b.voltage_v as f32)
                .f32(b.current_a as f32)
                .f32(b.consumed_mah as f32)
                .f32(b.remaining as f32)
                .f32(f32::NAN)
                .f32((b.internal_r_ohm / cells) as f32)
                .f32(b.compensated_v as f32)
                .u16(capacity)
                .u8(cells as u8)
                .u8(0)
                // PX4's warning: NONE 0, LOW 1, CRITICAL 2, EMERGENCY 3, BatteryLevel's order.
                .u8(b.level as u8);
            e.end_msg(at);
        }
        e.finish().unwrap_or(0)
    }

    fn status_topics(&self, buf: &mut [u8], core: &FlightCore, input: &TickInput<'_>) -> usize {
        let now = input.now_us;
        let tel = core.telemetry();
        let mut e = Enc::new(buf);
        let at = e.begin(ulog::kind::DATA);
        let failsafe = core.gcs_failsafe() || tel.last_kill.is_some() && !tel.armed;
        e.u16(VEHICLE_STATUS)
            .u64(now)
            .u64(if tel.armed { self.armed_since_us } else { 0 })
            .u8(nav_state(tel.mode))
            .u8(if tel.armed { 2 } else { 1 })
            .bool(failsafe)
            .bool(core.gcs_failsafe())
            .bool(tel.landed)
            .u8(tel.last_kill.map_or(0, |k| kill_code(&k)))
            .u32(input.health.flags);
        e.end_msg(at);
        let at = e.begin(ulog::kind::DATA);
        let used = self.ring.capacity() - self.ring.free();
        e.u16(LOGGER_STATUS)
            .u64(now)
            .f32((self.shared.bytes_written.load(Ordering::Relaxed) as f64 / 1024.0) as f32)
            .u32(self.dropouts as u32)
            .u32(used as u32)
            .u32(self.ring.capacity() as u32);
        e.end_msg(at);
        e.finish().unwrap_or(0)
    }

    /// STATUSTEXT since the last tick as logged strings ('L'); with no room, dropped.
    fn drain_text(&mut self, now_us: u64, buf: &mut [u8]) -> usize {
        let mut used = 0;
        while self.text.available() >= 3 {
            let mut head = [0u8; 3];
            self.text.pop(&mut head, u64::MAX);
            let n = u16::from_le_bytes([head[1], head[2]]) as usize;
            let mut text = [0u8; 200];
            self.text.pop(&mut text[..n], u64::MAX);
            let s = std::str::from_utf8(&text[..n]).unwrap_or("(not UTF-8)");
            if let Ok(k) = ulog::logging(&mut buf[used..], head[0], now_us, s) {
                used += k;
            }
        }
        used
    }
}

impl Drop for FlightLogger {
    /// Ends the file and waits for the writer to put every byte on disk.
    fn drop(&mut self) {
        if self.state == State::Logging {
            self.end();
        }
        // Dropping the command sender tells the writer to finish.
        let (dead, _) = std::sync::mpsc::sync_channel(1);
        drop(std::mem::replace(&mut self.cmds, dead));
        if let Some(h) = self.writer.take() {
            let _ = h.join();
        }
    }
}

/// An angle in [-π, π), rad.
fn wrap_pi(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

fn v3(v: &nalgebra::Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

fn param_value(kind: ParamKind, v: f64) -> ParamValue {
    match kind {
        ParamKind::Int32 => ParamValue::Int(v as i32),
        ParamKind::Real32 => ParamValue::Float(v as f32),
    }
}

/// SDLOG_RATE (Hz, 0 = every tick) as a period, µs.
fn fast_period_us(rate_hz: f64) -> u64 {
    if rate_hz > 0.0 {
        (1e6 / rate_hz) as u64
    } else {
        0
    }
}

fn max_bytes(mb: f64) -> u64 {
    (mb.max(1.0) * 1048576.0) as u64
}

/// PX4's ver_sw_release: 0xAABBCCTT (major, minor, patch, type 0xFF = release).
fn sw_release() -> u32 {
    let part = |s: &str| s.parse::<u32>().unwrap_or(0) & 0xFF;
    (part(env!("CARGO_PKG_VERSION_MAJOR")) << 24)
        | (part(env!("CARGO_PKG_VERSION_MINOR")) << 16)
        | (part(env!("CARGO_PKG_VERSION_PATCH")) << 8)
        | 0xFF
}

/// vehicle_status.kill_reason: 0 none, else the shared KillCause number.
fn kill_code(k: &crate::safety::KillReason) -> u8 {
    use crate::safety::KillReason::*;
    match k {
        RcSwitch => 1,
        RcLost => 2,
        ImuLost => 3,
        LidarLost => 4,
        Commanded => 5,
        Watchdog => 6,
        NonFinite => 7,
        ManualControlLost => 8,
        Geofence => 9,
    }
}

#[cfg(test)]
mod tests;
