//! The Raspberry Pi backend: the report's vehicle (Pi 3, MPU-9250 on I²C or SPI, FrSky
//! receiver on five GPIOs, LIDAR-Lite PWM, four DJI ESCs through a PCA9685) through
//! rppal. [`run`] is the whole flight process; `autopilot --hal pi` calls it.
//!
//! This module always builds: configuration is read and checked here, and only the rppal
//! glue (`backend`) needs the `pi` feature. Without it, [`run`] checks the configuration
//! and then says to rebuild with `--features pi`.
//!
//! Threads: the control thread (SCHED_FIFO, memory locked, absolute-deadline timer) runs
//! [`FlightLoop`](super::FlightLoop); the watchdog at one priority above it; one rppal
//! interrupt thread per input pin feeds the pulse decoders; the main thread waits.

use super::pinmap::{ImuBusKind, PinMap};
use super::Mounting;
use super::{LinkPort, NoLink};
use anyhow::{bail, Context, Result};
use params::{ParamSet, Vehicle};
use std::path::{Path, PathBuf};

#[cfg(feature = "pi")]
mod backend;
pub mod emu;
#[cfg(feature = "pi")]
pub mod glue;
pub mod pca_board;
pub mod sitl;
pub mod sources;
pub mod watch;

/// What the command line sets for `autopilot --hal pi`.
#[derive(Clone, Debug, PartialEq)]
pub struct PiOptions {
    /// The GPIO pin map (TOML), e.g. `params/pi-pins.toml`.
    pub pin_map: PathBuf,
    /// Parameter file (TOML, `NAME = value`) over the defaults.
    pub params: Option<PathBuf>,
    /// Vehicle file; `None` is the built-in report vehicle.
    pub vehicle: Option<PathBuf>,
    /// Ground station, rust-mavlink address syntax: `udpout:192.168.1.10:14550`.
    pub gcs: String,
    /// Control loop rate, Hz; `None` takes LOOP_RATE_HZ (0 there: 1000 Hz on SPI, 400 Hz
    /// on I²C).
    pub loop_rate_hz: Option<f64>,
    /// IMU bus; `None` takes the pin map's `[imu] bus`.
    pub bus: Option<ImuBusKind>,
}

impl Default for PiOptions {
    fn default() -> Self {
        PiOptions {
            pin_map: PathBuf::from("params/pi-pins.toml"),
            params: None,
            vehicle: None,
            gcs: "udpout:127.0.0.1:14550".into(),
            loop_rate_hz: None,
            bus: None,
        }
    }
}

impl PiOptions {
    /// From the flight command line's `--params FILE` (used when it exists, so a default
    /// name that was never saved is no error) and `--gcs` (`HOST:PORT` means
    /// `udpout:HOST:PORT`); the rest at defaults.
    pub fn from_cli(params: &Path, gcs: &str) -> Self {
        let gcs = if gcs.contains("udp") || gcs.contains("tcp") {
            gcs.to_string()
        } else {
            format!("udpout:{gcs}")
        };
        PiOptions {
            params: params.exists().then(|| params.to_path_buf()),
            gcs,
            ..PiOptions::default()
        }
    }
}

/// The configuration after reading and checking every file, before any hardware.
#[derive(Clone, Debug)]
pub struct PiConfig {
    pub params: ParamSet,
    pub vehicle: Vehicle,
    pub pins: PinMap,
    pub mounting: Mounting,
    pub bus: ImuBusKind,
    /// Control loop rate, Hz.
    pub rate_hz: f64,
    pub gcs: String,
    /// Things worth saying at start-up (a fast rate on a slow bus).
    pub warnings: Vec<String>,
}

/// Checks a ground-station address: any scheme of [`crate::link::transport::Address`]
/// (`udpout:`, `udpin:`, `udpbcast:`, `tcpout:`, `tcpin:`, `serial:PATH:BAUD`).
pub fn check_gcs_address(address: &str) -> Result<()> {
    crate::link::transport::Address::parse(address)
        .map(|_| ())
        .map_err(|e| anyhow::anyhow!("ground station address: {e}"))
}

/// The loop rate: the option, else LOOP_RATE_HZ, else by bus.
fn loop_rate(
    opts: &PiOptions,
    params: &ParamSet,
    bus: ImuBusKind,
    warnings: &mut Vec<String>,
) -> Result<f64> {
    let wanted = opts
        .loop_rate_hz
        .unwrap_or(params.get(params::Param::LOOP_RATE_HZ));
    let rate = if wanted == 0.0 {
        match bus {
            ImuBusKind::Spi => 1000.0,
            ImuBusKind::I2c => 400.0,
        }
    } else {
        wanted
    };
    if !(50.0..=2000.0).contains(&rate) {
        bail!("loop rate {rate} Hz: use 50 to 2000 Hz");
    }
    if bus == ImuBusKind::I2c && rate > 400.0 {
        warnings.push(format!(
            "loop rate {rate} Hz with the IMU on I2C: at 400 kHz a 14-byte read takes ~0.38 ms and a PCA9685 write ~0.43 ms; above 400 Hz raise the bus (dtparam=i2c_arm_baudrate=600000, out of spec, as the report did) or use SPI"
        ));
    }
    Ok(rate)
}

/// Reads and checks the parameter file, vehicle file and pin map, without hardware.
pub fn prepare(opts: &PiOptions) -> Result<PiConfig> {
    let params = match &opts.params {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            ParamSet::from_toml(&text).with_context(|| path.display().to_string())?
        }
        None => ParamSet::default(),
    };
    let vehicle = match &opts.vehicle {
        Some(path) => Vehicle::load(path)?,
        None => Vehicle::default(),
    };
    let mut pins = PinMap::load(&opts.pin_map)?;
    if let Some(bus) = opts.bus {
        pins.imu.bus = bus;
        // The override may move the IMU onto pins the map uses for something else.
        pins.validate(&format!("{} with the IMU on {bus}", opts.pin_map.display()))?;
    }
    check_gcs_address(&opts.gcs)?;
    if let (Some(gps), Ok(crate::link::transport::Address::Serial { path, .. })) =
        (&pins.gps, crate::link::transport::Address::parse(&opts.gcs))
    {
        if path.as_path() == Path::new(&gps.device) {
            bail!(
                "the ground station ({}) and the GPS ([gps] in {}) are both on {}: give one of them another port",
                opts.gcs,
                opts.pin_map.display(),
                path.display()
            );
        }
    }
    let mounting = Mounting::from_params(&params)?;
    let mut warnings = Vec::new();
    let bus = pins.imu.bus;
    let rate_hz = loop_rate(opts, &params, bus, &mut warnings)?;
    Ok(PiConfig {
        params,
        vehicle,
        pins,
        mounting,
        bus,
        rate_hz,
        gcs: opts.gcs.clone(),
        warnings,
    })
}

/// The whole Pi flight process: check the configuration, open the hardware (motors first,
/// so the ESCs see the off pulse at once), start-up the IMU, run the control loop until
/// SIGINT/SIGTERM, and cut the motors on every way out. On a machine that is not a Pi it
/// returns an error saying so.
///
/// No MAVLink link is attached here (the vehicle can then not be armed); the link's owner
/// calls [`run_with_link`].
pub fn run(opts: PiOptions) -> Result<()> {
    let cfg = prepare(&opts)?;
    crate::say!("autopilot: warning: no MAVLink link attached (ground station {}): the vehicle cannot be armed", cfg.gcs);
    launch(cfg, NoLink, None)
}

/// [`run`] with a ground link: `link` runs on the control thread, once before and once
/// after every step, and must never block.
pub fn run_with_link<K: LinkPort + Send + 'static>(opts: PiOptions, link: K) -> Result<()> {
    launch(prepare(&opts)?, link, None)
}

/// [`run_with_link`] with the flight log (`crate::link::log_transfer::attach`).
pub fn run_with_link_and_log<K: LinkPort + Send + 'static>(
    opts: PiOptions,
    link: K,
    log: crate::log::LogSetup,
) -> Result<()> {
    launch(prepare(&opts)?, link, Some(log))
}

fn launch<K: LinkPort + Send + 'static>(
    cfg: PiConfig,
    link: K,
    log: Option<crate::log::LogSetup>,
) -> Result<()> {
    for w in &cfg.warnings {
        crate::say!("autopilot: warning: {w}");
    }
    #[cfg(feature = "pi")]
    {
        backend::run(cfg, link, log)
    }
    #[cfg(not(feature = "pi"))]
    {
        let _ = (cfg, link, log);
        bail!("this autopilot was built without the Raspberry Pi backend: rebuild with `cargo build --release -p autopilot --features pi`")
    }
}

/// Writes the off pulse and exits: for systemd's `ExecStopPost=`, which runs after the
/// flight process ends in any way, SIGKILL included (the PCA9685 would otherwise keep the
/// last pulse).
pub fn motors_off(pin_map: &Path, params: Option<&Path>) -> Result<()> {
    bench_tool(BenchTool::MotorsOff, pin_map, params)
}

/// `autopilot esc-calibrate`: the ESC range calibration at the console (esc_cal_cli.rs),
/// on the motors the pin map wires. Timings from CAL_ESC_HIGH_T / CAL_ESC_LOW_T.
pub fn esc_calibrate(pin_map: &Path, params: Option<&Path>) -> Result<()> {
    bench_tool(BenchTool::EscCalibrate, pin_map, params)
}

/// The one-shot tools that drive the motors without flying.
#[derive(Clone, Copy, Debug)]
enum BenchTool {
    MotorsOff,
    EscCalibrate,
}

/// Runs `tool` on the motors of `pin_map` with the parameters of `params`; both tools load
/// the same files and need the Pi backend.
fn bench_tool(tool: BenchTool, pin_map: &Path, params: Option<&Path>) -> Result<()> {
    let opts = PiOptions {
        pin_map: pin_map.to_path_buf(),
        params: params.map(Path::to_path_buf),
        ..PiOptions::default()
    };
    let cfg = prepare(&opts)?;
    #[cfg(feature = "pi")]
    {
        match tool {
            BenchTool::MotorsOff => backend::motors_off(&cfg),
            BenchTool::EscCalibrate => backend::esc_calibrate(&cfg),
        }
    }
    #[cfg(not(feature = "pi"))]
    {
        let _ = (cfg, tool);
        bail!("this autopilot was built without the Raspberry Pi backend: rebuild with `--features pi`")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example() -> PiOptions {
        PiOptions {
            pin_map: PathBuf::from(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../params/pi-pins.toml"
            )),
            ..PiOptions::default()
        }
    }

    #[test]
    fn defaults_pick_the_rate_by_bus() {
        let cfg = prepare(&example()).unwrap();
        assert_eq!(cfg.bus, ImuBusKind::I2c);
        assert_eq!(cfg.rate_hz, 400.0);
        assert!(cfg.warnings.is_empty());
        // `--bus spi` over the example: the IMU takes the flow sensor's chip select.
        let err = prepare(&PiOptions {
            bus: Some(ImuBusKind::Spi),
            ..example()
        })
        .unwrap_err();
        assert!(
            format!("{err:#}").contains("SPI0 CE0 (PMW3901 flow)"),
            "{err:#}"
        );
        let text = std::fs::read_to_string(example().pin_map).unwrap();
        let (head, tail) = text.split_at(text.find("[flow]").unwrap());
        let no_flow = format!("{head}{}", &tail[tail.find("[gps]").unwrap()..]);
        let path = std::env::temp_dir().join(format!("pins-no-flow-{}.toml", std::process::id()));
        std::fs::write(&path, no_flow).unwrap();
        let spi = prepare(&PiOptions {
            bus: Some(ImuBusKind::Spi),
            pin_map: path.clone(),
            ..example()
        });
        let _ = std::fs::remove_file(&path);
        assert_eq!(spi.unwrap().rate_hz, 1000.0);
        let fast = prepare(&PiOptions {
            loop_rate_hz: Some(1000.0),
            ..example()
        })
        .unwrap();
        assert!(fast.warnings[0].contains("600000"), "{:?}", fast.warnings);
        assert!(prepare(&PiOptions {
            loop_rate_hz: Some(5000.0),
            ..example()
        })
        .is_err());
    }

    #[test]
    fn from_cli_takes_what_the_flight_command_line_has() {
        let o = PiOptions::from_cli(Path::new("/nonexistent/params.toml"), "192.168.1.10:14550");
        assert_eq!(o.gcs, "udpout:192.168.1.10:14550");
        assert_eq!(
            o.params, None,
            "a params file that was never saved is no error"
        );
        let o = PiOptions::from_cli(&example().pin_map, "tcpout:10.0.0.2:5760");
        assert_eq!(o.gcs, "tcpout:10.0.0.2:5760");
        assert!(o.params.is_some());
    }

    #[test]
    fn bad_addresses_and_files_are_named() {
        check_gcs_address("udpout:192.168.1.10:14550").unwrap();
        check_gcs_address("tcpout:localhost:5760").unwrap();
        check_gcs_address("serial:/dev/ttyAMA0:57600").unwrap();
        for bad in [
            "192.168.1.10:14550",
            "udpout:host",
            "udpout::14550",
            "udpout:host:99999",
        ] {
            assert!(check_gcs_address(bad).is_err(), "{bad}");
        }
        let refused = |opts: PiOptions, says: &str| {
            let err = format!("{:#}", prepare(&opts).unwrap_err());
            assert!(err.contains(says), "{err}");
        };
        let serial_gcs = PiOptions {
            gcs: "serial:/dev/serial0:57600".into(),
            ..example()
        };
        refused(serial_gcs, "and the GPS ([gps] in");
        let missing_pins = PiOptions {
            pin_map: "/nonexistent/pins.toml".into(),
            ..example()
        };
        refused(missing_pins, "/nonexistent/pins.toml");
    }
}
