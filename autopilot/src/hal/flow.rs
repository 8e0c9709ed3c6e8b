//! Optical flow as MAVLink OPTICAL_FLOW_RAD carries it: flow integrated over a window, in
//! radians about the sensor's axes, with a quality. [`FlowAccumulator`] turns a flow
//! sensor's motion counts (a PMW3901 read at ~100 Hz, see [`super::pmw3901`]) into those
//! samples; it is pure (time comes in as an argument).

use super::mailbox::Mailbox;

/// One integration window of optical flow, the fields of MAVLink OPTICAL_FLOW_RAD.
///
/// Axes follow OPTICAL_FLOW_RAD: `integrated_x_rad` is flow about the sensor's x axis (a
/// right-handed rotation about x gives positive flow; moving along +y gives negative flow),
/// `integrated_y_rad` about y (moving along +x gives positive flow).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FlowSample {
    /// End of the window, monotonic µs.
    pub timestamp_us: u64,
    /// Length of the window, µs. Divide the integrals by it for rates.
    pub integration_time_us: u32,
    /// Flow about x over the window, rad.
    pub integrated_x_rad: f64,
    /// Flow about y over the window, rad.
    pub integrated_y_rad: f64,
    /// Gyro integrals over the window, rad; 0 when the sensor has no gyro (the PMW3901
    /// has none: the estimator compensates rotation from the IMU).
    pub integrated_xgyro_rad: f64,
    pub integrated_ygyro_rad: f64,
    pub integrated_zgyro_rad: f64,
    /// 0 (no valid flow) to 255 (best).
    pub quality: u8,
    /// Age of `distance_m` at `timestamp_us`, µs (0 when unknown).
    pub time_delta_distance_us: u32,
    /// Distance to the flow field's centre, m; `None` when the sensor does not measure it
    /// (the PMW3901 does not: the LIDAR does).
    pub distance_m: Option<f64>,
}

/// A flow sensor: `Some` when a new integration window is complete.
pub trait FlowSource {
    fn sample(&mut self, now_us: u64) -> Option<FlowSample>;
}

impl<S: FlowSource + ?Sized> FlowSource for Box<S> {
    fn sample(&mut self, now_us: u64) -> Option<FlowSample> {
        (**self).sample(now_us)
    }
}

/// No flow sensor.
pub struct NoFlow;

impl FlowSource for NoFlow {
    fn sample(&mut self, _now_us: u64) -> Option<FlowSample> {
        None
    }
}

/// The flow poller's output as the control thread reads it: each sample once.
impl FlowSource for Mailbox<FlowSample> {
    fn sample(&mut self, _now_us: u64) -> Option<FlowSample> {
        self.take()
    }
}

/// One motion read of a flow sensor, in its own counts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MotionCounts {
    pub delta_x: i16,
    pub delta_y: i16,
    /// Surface quality (PMW3901 SQUAL): how much texture the sensor sees.
    pub squal: u8,
    /// Exposure time in the sensor's clocks (PMW3901 Shutter); long in the dark.
    pub shutter: u16,
}

/// Settings of [`FlowAccumulator`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FlowAccumulatorConfig {
    /// Radians of flow per motion count.
    pub rad_per_count: f64,
    /// Length of one integration window, µs (10 000: 100 Hz samples).
    pub window_us: u32,
    /// Sensor yaw relative to the body, degrees, a multiple of 90 (PX4's SENS_FLOW_ROT):
    /// the integrals are rotated by it into the body's x/y.
    pub yaw_deg: i32,
}

/// Sums motion counts into [`FlowSample`]s, one per window.
#[derive(Clone, Debug)]
pub struct FlowAccumulator {
    cfg: FlowAccumulatorConfig,
    start_us: Option<u64>,
    sum_x: i64,
    sum_y: i64,
    quality_sum: u32,
    reads: u32,
    /// Reads the sensor itself flagged unusable (dark or featureless), whose motion was
    /// dropped.
    rejected: u32,
}

impl FlowAccumulator {
    pub fn new(cfg: FlowAccumulatorConfig) -> Self {
        FlowAccumulator {
            cfg,
            start_us: None,
            sum_x: 0,
            sum_y: 0,
            quality_sum: 0,
            reads: 0,
            rejected: 0,
        }
    }

    /// Reads dropped as unusable since start-up.
    pub fn rejected(&self) -> u32 {
        self.rejected
    }

    /// Starts the first window without a read (after the sensor's start-up).
    pub fn start(&mut self, now_us: u64) {
        self.start_us = Some(now_us);
    }

    /// Adds one read taken at `now_us` (its counts cover the time since the previous
    /// read) and returns a sample when the window is full. `quality` is the read's quality
    /// (0 drops its motion). The first read only opens the window.
    pub fn add(&mut self, m: MotionCounts, quality: u8, now_us: u64) -> Option<FlowSample> {
        let Some(start) = self.start_us else {
            self.start_us = Some(now_us);
            return None;
        };
        if quality == 0 {
            self.rejected += 1;
        } else {
            self.sum_x += i64::from(m.delta_x);
            self.sum_y += i64::from(m.delta_y);
        }
        self.quality_sum += u32::from(quality);
        self.reads += 1;
        let elapsed = now_us.saturating_sub(start);
        if elapsed < u64::from(self.cfg.window_us) {
            return None;
        }
        let (x, y) = rotate_yaw(
            self.sum_x as f64 * self.cfg.rad_per_count,
            self.sum_y as f64 * self.cfg.rad_per_count,
            self.cfg.yaw_deg,
        );
        let sample = FlowSample {
            timestamp_us: now_us,
            integration_time_us: elapsed.min(u64::from(u32::MAX)) as u32,
            integrated_x_rad: x,
            integrated_y_rad: y,
            integrated_xgyro_rad: 0.0,
            integrated_ygyro_rad: 0.0,
            integrated_zgyro_rad: 0.0,
            quality: (self.quality_sum / self.reads) as u8,
            time_delta_distance_us: 0,
            distance_m: None,
        };
        self.start_us = Some(now_us);
        self.sum_x = 0;
        self.sum_y = 0;
        self.quality_sum = 0;
        self.reads = 0;
        Some(sample)
    }
}

/// Rotates (x, y) by a yaw that is a multiple of 90° (exact, no trigonometry).
fn rotate_yaw(x: f64, y: f64, yaw_deg: i32) -> (f64, f64) {
    match yaw_deg.rem_euclid(360) {
        90 => (-y, x),
        180 => (-x, -y),
        270 => (y, -x),
        _ => (x, y),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn acc(yaw_deg: i32) -> FlowAccumulator {
        FlowAccumulator::new(FlowAccumulatorConfig {
            rad_per_count: 0.002,
            window_us: 10_000,
            yaw_deg,
        })
    }

    fn counts(dx: i16, dy: i16) -> MotionCounts {
        MotionCounts {
            delta_x: dx,
            delta_y: dy,
            squal: 100,
            shutter: 200,
        }
    }

    #[test]
    fn counts_sum_over_the_window_into_radians() {
        let mut a = acc(0);
        a.start(1_000_000);
        assert_eq!(a.add(counts(3, -2), 100, 1_004_000), None);
        let s = a.add(counts(7, -8), 50, 1_010_500).unwrap();
        assert_eq!(s.timestamp_us, 1_010_500);
        assert_eq!(s.integration_time_us, 10_500);
        assert!((s.integrated_x_rad - 10.0 * 0.002).abs() < 1e-12);
        assert!((s.integrated_y_rad + 10.0 * 0.002).abs() < 1e-12);
        assert_eq!(s.quality, 75);
        assert_eq!(s.distance_m, None);
        // The next window starts where this one ended and starts from zero.
        let s = a.add(counts(1, 1), 100, 1_020_500).unwrap();
        assert_eq!(s.integration_time_us, 10_000);
        assert!((s.integrated_x_rad - 0.002).abs() < 1e-12);
    }

    #[test]
    fn unusable_reads_add_time_but_no_motion_and_lower_the_quality() {
        let mut a = acc(0);
        a.start(0);
        assert_eq!(a.add(counts(100, 100), 0, 5_000), None);
        let s = a.add(counts(5, 0), 200, 10_000).unwrap();
        assert!((s.integrated_x_rad - 0.01).abs() < 1e-12);
        assert_eq!(s.quality, 100);
        assert_eq!(a.rejected(), 1);
    }

    #[test]
    fn the_first_read_only_opens_the_window() {
        let mut a = acc(0);
        assert_eq!(a.add(counts(50, 50), 100, 0), None);
        let s = a.add(counts(1, 0), 100, 10_000).unwrap();
        assert!((s.integrated_x_rad - 0.002).abs() < 1e-12);
    }

    #[test]
    fn sensor_yaw_rotates_into_the_body() {
        let mut a = acc(90);
        a.start(0);
        let s = a.add(counts(10, 0), 100, 10_000).unwrap();
        assert!(s.integrated_x_rad.abs() < 1e-12);
        assert!((s.integrated_y_rad - 0.02).abs() < 1e-12);
        assert_eq!(rotate_yaw(1.0, 2.0, 180), (-1.0, -2.0));
        assert_eq!(rotate_yaw(1.0, 2.0, -90), (2.0, -1.0));
    }
}
