//! Opens the Pi's hardware in a safe order and runs the flight process.

use super::glue::{capture_edges, PiI2c, PiOutput, PiSpiDevice, PiUart, SoftPwmMotors};
use super::pca_board::PcaBoard;
use super::sources::{self, Running};
use super::watch::FrozenGuard;
use super::PiConfig;
use crate::flight::FlightCore;
use crate::hal::bus::{I2cImuBus, SpiImuBus};
use crate::hal::control_loop::{run_loop, LoopConfig};
use crate::hal::failsafe::{self, install_panic_hook, install_stop_signals};
use crate::hal::flow::FlowSample;
use crate::hal::gps::GpsSample;
use crate::hal::gps_local::{GpsGate, GpsPosition};
use crate::hal::ina219::{Ina219, Ina219Config};
use crate::hal::mailbox::Mailbox;
use crate::hal::mpu9250::{Mpu9250, Mpu9250Config};
use crate::hal::pca9685::{Pca9685Config, Pca9685Motors};
use crate::hal::pinmap::{ImuBusKind, MotorWiring};
use crate::hal::poller::Poller;
use crate::hal::pulse::{SharedLidar, SharedRc};
use crate::hal::rt::{self, PeriodicTimer};
use crate::hal::{
    BatterySource, FlightLoop, ImuSource, LinkPort, LoopStats, MotorGuard, Motors, SharedMotors,
    StdDelay, Watchdog,
};
use anyhow::{anyhow, Context, Result};
use rppal::gpio::Gpio;
use std::time::Duration;

fn open_gpio() -> Result<Gpio> {
    Gpio::new().map_err(|e| {
        anyhow!("cannot open the Raspberry Pi's GPIO ({e}): `--hal pi` needs a Raspberry Pi with /dev/gpiomem and /dev/gpiochip0; is this one?")
    })
}

/// The motor output named by the pin map, already putting out the off pulse.
fn open_motors(gpio: &Gpio, cfg: &PiConfig) -> Result<Box<dyn Motors + Send>> {
    match &cfg.pins.motors {
        MotorWiring::Pca9685 {
            i2c_bus,
            address,
            channels,
            oe_pin,
        } => {
            let oe = match oe_pin {
                Some(p) => Some(PiOutput(
                    gpio.get(*p)
                        .with_context(|| format!("GPIO {p} (PCA9685 OE)"))?
                        .into_output_low(),
                )),
                None => None,
            };
            let pca_cfg = Pca9685Config {
                address: *address,
                channels: *channels,
                oscillator_hz: cfg.params.get(params::Param::PI_PCA_OSC_HZ),
                frame_hz: cfg.vehicle.motor.esc_rate_hz,
            };
            let pca = Pca9685Motors::start(
                PiI2c::open(*i2c_bus)?,
                format!("I2C bus {i2c_bus}"),
                pca_cfg,
                &mut StdDelay,
            )?;
            Ok(Box::new(PcaBoard { pca, oe }))
        }
        MotorWiring::Gpio { pins } => {
            crate::say!("autopilot: warning: motors on software-timed PWM: expect tens of µs of jitter and 4 busy threads (a PCA9685 is recommended)");
            Ok(Box::new(SoftPwmMotors::open(gpio, *pins)?))
        }
    }
}

fn open_imu(cfg: &PiConfig) -> Result<Box<dyn ImuSource + Send>> {
    let imu_cfg = Mpu9250Config::from_params(&cfg.params, &cfg.mounting);
    let w = &cfg.pins.imu;
    let mut delay = StdDelay;
    Ok(match cfg.bus {
        ImuBusKind::I2c => {
            let i2c = PiI2c::open(w.i2c_bus)?;
            if let Some(hz) = i2c.clock_hz() {
                crate::say!("autopilot: I2C bus {} at {} kHz", w.i2c_bus, hz / 1000);
            }
            Box::new(FrozenGuard::new(
                Mpu9250::start(
                    I2cImuBus::new(i2c, format!("I2C bus {}", w.i2c_bus), w.address),
                    &imu_cfg,
                    &mut delay,
                )?,
                "MPU-9250",
            ))
        }
        ImuBusKind::Spi => {
            let name = format!("SPI{} CE{}", w.spi_bus, w.chip_select);
            let regs = PiSpiDevice::open(
                w.spi_bus,
                w.chip_select,
                cfg.params.get(params::Param::PI_SPI_REG_HZ) as u32,
            )?;
            let data = PiSpiDevice::open(
                w.spi_bus,
                w.chip_select,
                cfg.params.get(params::Param::PI_SPI_DATA_HZ) as u32,
            )?;
            Box::new(FrozenGuard::new(
                Mpu9250::start(
                    SpiImuBus::new(regs, name).with_data_device(data),
                    &imu_cfg,
                    &mut delay,
                )?,
                "MPU-9250",
            ))
        }
    })
}

pub(super) fn run<K: LinkPort + Send + 'static>(
    cfg: PiConfig,
    mut link: K,
    log: Option<crate::log::LogSetup>,
) -> Result<()> {
    let gpio = open_gpio()?;
    // Motors first: the ESCs see 1 ms before anything else can fail, and from here every
    // way out passes the guard.
    let motors = SharedMotors::new(open_motors(&gpio, &cfg)?);
    let guard = MotorGuard::new(motors.clone());
    install_panic_hook(motors.clone());
    install_stop_signals()?;

    let imu = open_imu(&cfg)?;
    let rc = SharedRc::new(cfg.params.get(params::Param::RC_LOSS_T));
    let lidar = SharedLidar::new(cfg.params.get(params::Param::LIDAR_LOSS_T))
        .with_offset(cfg.params.get(params::Param::SENS_LIDAR_OFF));
    const RC_NAMES: [&str; 5] = [
        "RC roll",
        "RC pitch",
        "RC yaw",
        "RC throttle",
        "RC arm/kill",
    ];
    let mut inputs = Vec::new();
    for (i, pin) in cfg.pins.rc.pins.iter().enumerate() {
        inputs.push(capture_edges(&gpio, *pin, RC_NAMES[i], rc.channel(i))?);
    }
    inputs.push(capture_edges(
        &gpio,
        cfg.pins.lidar.pin,
        "LIDAR",
        lidar.pulse(),
    )?);

    let battery = open_battery(&cfg)?;
    // Optional: a missing one is a warning and the vehicle flies without it.
    let (flow_poller, flow) = split(open_flow(&cfg));
    let (gps_poller, gps) = split(open_gps(&cfg));
    let mut core = FlightCore::new(cfg.vehicle.clone(), cfg.params.clone())
        .map_err(|e| anyhow!("the parameters give no stabilising controller: {e}"))?;
    // A new vehicle names every sensor it has not calibrated at pre-arm.
    core.set_calibration_required(true);
    let loop_cfg = LoopConfig {
        rate_hz: cfg.rate_hz,
        motor_fail_s: cfg.params.get(params::Param::LOOP_WDOG_T),
        ..LoopConfig::default()
    };
    let priority = cfg.params.get(params::Param::PI_RT_PRIO) as i32;
    let watchdog_timeout = Duration::from_secs_f64(cfg.params.get(params::Param::LOOP_WDOG_T));
    let mounting = cfg.mounting;
    let loop_motors = motors.clone();
    crate::say!(
        "autopilot: flying at {} Hz, IMU on {}, ground station {}",
        cfg.rate_hz,
        cfg.bus,
        cfg.gcs
    );

    let control =
        std::thread::Builder::new()
            .name("flight".into())
            .spawn(move || -> Result<()> {
                for w in rt::make_realtime(priority) {
                    crate::say!("autopilot: warning: {w}");
                }
                let mut fl = FlightLoop::new(
                    core,
                    imu,
                    rc,
                    lidar,
                    loop_motors.clone(),
                    mounting,
                    loop_cfg,
                );
                let watchdog = Watchdog::spawn_rt(
                    fl.heartbeat(),
                    watchdog_timeout,
                    loop_motors,
                    (priority + 1).min(99),
                );
                fl.set_watchdog_flag(watchdog.tripped_flag());
                if let Some(setup) = log {
                    let logger = crate::log::FlightLogger::start(setup, fl.core());
                    fl.set_logger(logger);
                }
                // bring-up (issue 10): the INA219, if the pin map has one.
                if let Some(b) = battery {
                    fl.set_battery_source(b);
                }
                if let Some(f) = flow {
                    fl.set_flow_source(Box::new(f));
                }
                // GPS feeds today's Navigator as local NED fixes, home at the first good one.
                if let Some(g) = gps {
                    fl.set_position_source(Box::new(GpsPosition::new(g, GpsGate::default())));
                }
                let mut timer = PeriodicTimer::new(loop_cfg.rate_hz);
                let mut stats = LoopStats::new((1e6 / loop_cfg.rate_hz) as u32);
                let result = run_loop(
                    &mut fl,
                    &mut link,
                    &mut timer,
                    &mut stats,
                    &failsafe::stop_requested,
                );
                drop(watchdog);
                // The log's last bytes reach the disk before the process ends.
                fl.finish_log();
                let mut text = [0u8; 50];
                crate::say!("autopilot: {}", stats.status_text(&mut text));
                result.map_err(anyhow::Error::from)
            })?;
    let result = control
        .join()
        .unwrap_or_else(|_| Err(anyhow!("the control thread panicked; the motors were cut")));
    drop(inputs);
    drop((flow_poller, gps_poller));
    drop(guard);
    result
}

/// The poller stays with the main thread; the samples go to the control thread.
fn split<T>(r: Option<Running<T>>) -> (Option<Poller>, Option<Mailbox<T>>) {
    match r {
        Some(Running { poller, samples }) => (Some(poller), Some(samples)),
        None => (None, None),
    }
}

/// The PMW3901, when the pin map lists one and it answers.
fn open_flow(cfg: &PiConfig) -> Option<Running<FlowSample>> {
    let Some(w) = &cfg.pins.flow else {
        crate::say!("autopilot: no [flow] in the pin map: no optical flow");
        return None;
    };
    let spi = PiSpiDevice::open_mode(
        w.spi_bus,
        w.chip_select,
        w.clock_hz,
        rppal::spi::Mode::Mode3,
    );
    match sources::start_flow(spi, w, &mut StdDelay, rt::monotonic_us) {
        Ok(r) => {
            crate::say!(
                "autopilot: optical flow: PMW3901 on SPI{} CE{}",
                w.spi_bus,
                w.chip_select
            );
            Some(r)
        }
        Err(e) => {
            crate::say!("autopilot: warning: {e}");
            None
        }
    }
}

/// The GPS, when the pin map lists one and its port opens; silence is warned later.
fn open_gps(cfg: &PiConfig) -> Option<Running<GpsSample>> {
    let Some(w) = &cfg.pins.gps else {
        crate::say!("autopilot: no [gps] in the pin map: no GPS");
        return None;
    };
    let port = PiUart::open(&w.device, w.baud);
    let warn: fn(&str) = |m| crate::say!("autopilot: warning: {m}");
    match sources::start_gps(port, w, &mut StdDelay, rt::monotonic_us, warn) {
        Ok(r) => {
            crate::say!(
                "autopilot: GPS on {} at {} baud, {} Hz",
                w.device,
                w.baud,
                w.rate_hz
            );
            Some(r)
        }
        Err(e) => {
            crate::say!("autopilot: warning: {e}");
            None
        }
    }
}

/// The INA219 on the pack lead, when the pin map lists one.
fn open_battery(cfg: &PiConfig) -> Result<Option<Box<dyn BatterySource + Send>>> {
    let Some(b) = &cfg.pins.battery else {
        crate::say!("autopilot: no [battery] in the pin map: the battery is not watched");
        return Ok(None);
    };
    let ina = Ina219::start(
        PiI2c::open(b.i2c_bus)?,
        format!("I2C bus {}", b.i2c_bus),
        Ina219Config {
            address: b.address,
            shunt_ohm: b.shunt_ohm,
            ..Ina219Config::default()
        },
    )?;
    Ok(Some(Box::new(ina)))
}

pub(super) fn esc_calibrate(cfg: &PiConfig) -> Result<()> {
    let gpio = open_gpio()?;
    let mut m = open_motors(&gpio, cfg)?;
    let esc = crate::bringup::esc_cal::EscCalConfig::from_params(&cfg.params);
    let t0 = std::time::Instant::now();
    crate::hal::esc_cal_cli::run(
        &mut m,
        esc,
        &mut std::io::stdin().lock(),
        &mut std::io::stdout(),
        &mut || t0.elapsed().as_micros() as u64,
        &mut std::thread::sleep,
    )
}

pub(super) fn motors_off(cfg: &PiConfig) -> Result<()> {
    let gpio = open_gpio()?;
    let mut m = open_motors(&gpio, cfg)?;
    m.off();
    Ok(())
}
