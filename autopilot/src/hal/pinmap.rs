//! The GPIO pin map (TOML, `params/pi-pins.toml`): which BCM pin carries what. It is
//! checked at start-up, before any pin is touched: a pin used twice, or one a Raspberry
//! Pi 3 does not have (BCM 0–27), is refused with an error naming the pins and their uses.
//!
//! Bus pins count as used: I²C bus 1 is GPIO 2 (SDA) and 3 (SCL); SPI0 is GPIO 9 (MISO),
//! 10 (MOSI), 11 (SCLK) and 8 (CE0) or 7 (CE1); SPI1 is GPIO 19, 20, 21 and 18/17/16.
//! Several devices on one bus share its pins without conflict.

use serde::Deserialize;
use std::fmt;
use std::path::Path;

/// Highest BCM GPIO on the Raspberry Pi 3's header.
pub const MAX_GPIO: u8 = 27;

/// How the IMU is wired.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ImuBusKind {
    I2c,
    Spi,
}

impl std::str::FromStr for ImuBusKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "i2c" => Ok(ImuBusKind::I2c),
            "spi" => Ok(ImuBusKind::Spi),
            other => Err(format!("IMU bus {other:?}: use i2c or spi")),
        }
    }
}

impl fmt::Display for ImuBusKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ImuBusKind::I2c => "i2c",
            ImuBusKind::Spi => "spi",
        })
    }
}

fn default_i2c_bus() -> u8 {
    1
}
fn default_mpu_address() -> u8 {
    0x68
}
fn default_pca_address() -> u8 {
    0x40
}

#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuWiring {
    pub bus: ImuBusKind,
    /// `/dev/i2c-N` (I²C only).
    #[serde(default = "default_i2c_bus")]
    pub i2c_bus: u8,
    /// 0x68, or 0x69 with AD0 high (I²C only).
    #[serde(default = "default_mpu_address")]
    pub address: u8,
    /// SPI bus 0 or 1 (`/dev/spidevB.C`).
    #[serde(default)]
    pub spi_bus: u8,
    /// SPI chip select.
    #[serde(default)]
    pub chip_select: u8,
}

#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RcWiring {
    /// Roll, pitch, yaw, throttle, arm/kill.
    pub pins: [u8; 5],
}

#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LidarWiring {
    pub pin: u8,
}

#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(tag = "driver", rename_all = "lowercase", deny_unknown_fields)]
pub enum MotorWiring {
    /// A PCA9685 board on I²C (the recommended output: hardware-timed).
    Pca9685 {
        #[serde(default = "default_i2c_bus")]
        i2c_bus: u8,
        #[serde(default = "default_pca_address")]
        address: u8,
        /// PCA9685 output of motors 1..4.
        channels: [u8; 4],
        /// GPIO wired to the board's OE pin: driven high, it stops every output.
        #[serde(default)]
        oe_pin: Option<u8>,
    },
    /// Software-timed PWM on four GPIOs (the report's wiring; tens of µs of jitter).
    Gpio { pins: [u8; 4] },
}

#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PinMap {
    pub imu: ImuWiring,
    pub rc: RcWiring,
    pub lidar: LidarWiring,
    pub motors: MotorWiring,
    /// The battery's INA219 power monitor; without it the battery is not watched.
    #[serde(default)]
    pub battery: Option<BatteryWiring>,
    /// A PMW3901 optical flow sensor on SPI; without it there is no flow.
    #[serde(default)]
    pub flow: Option<FlowWiring>,
    /// A GPS receiver on a serial port; without it there is no GPS.
    #[serde(default)]
    pub gps: Option<GpsWiring>,
}

fn default_flow_clock_hz() -> u32 {
    2_000_000
}
fn default_rad_per_count() -> f64 {
    super::pmw3901::RAD_PER_COUNT
}
fn default_gps_device() -> String {
    "/dev/serial0".into()
}
fn default_gps_baud() -> u32 {
    115_200
}
fn default_gps_rate_hz() -> f64 {
    5.0
}

/// A PMW3901 on SPI (mode 3, at most 2 MHz).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlowWiring {
    /// SPI bus 0 or 1 (`/dev/spidevB.C`).
    #[serde(default)]
    pub spi_bus: u8,
    #[serde(default)]
    pub chip_select: u8,
    #[serde(default = "default_flow_clock_hz")]
    pub clock_hz: u32,
    /// The sensor's yaw relative to the body, degrees: 0, 90, 180 or 270.
    #[serde(default)]
    pub yaw_deg: i32,
    /// Flow per motion count, rad (1/500 after PX4; depends on the lens).
    #[serde(default = "default_rad_per_count")]
    pub rad_per_count: f64,
}

/// A GPS receiver (u-blox UBX, or any NMEA one) on a serial port.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GpsWiring {
    /// `/dev/serial0` is the header's UART (GPIO 14 TXD, 15 RXD); a USB receiver is
    /// `/dev/ttyACM0`.
    #[serde(default = "default_gps_device")]
    pub device: String,
    /// The baud rate a u-blox receiver is switched to (and an NMEA-only one must send at).
    #[serde(default = "default_gps_baud")]
    pub baud: u32,
    /// Solutions per second, 1 to 20.
    #[serde(default = "default_gps_rate_hz")]
    pub rate_hz: f64,
}

impl GpsWiring {
    /// Whether the device is the header's UART (so GPIO 14 and 15 are taken).
    pub fn on_header_uart(&self) -> bool {
        matches!(
            self.device.as_str(),
            "/dev/serial0" | "/dev/ttyAMA0" | "/dev/ttyS0"
        )
    }
}

/// Baud rates a u-blox receiver's UART supports.
pub const GPS_BAUDS: [u32; 8] = [4800, 9600, 19200, 38400, 57600, 115_200, 230_400, 460_800];

/// An INA219 on I²C with the pack current through an external shunt.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BatteryWiring {
    #[serde(default = "default_i2c_bus")]
    pub i2c_bus: u8,
    /// 0x40..0x4F by the A0/A1 jumpers; 0x41 (A0 to VS+) keeps clear of a PCA9685 at 0x40.
    pub address: u8,
    /// The current shunt, Ω.
    pub shunt_ohm: f64,
}

/// Everything wrong with a pin map, each problem on its own.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("pin map {origin}: {}", problems.join("; "))]
pub struct PinMapError {
    pub origin: String,
    pub problems: Vec<String>,
}

/// Who owns a pin; devices on one bus share its pins.
#[derive(Clone, Debug, PartialEq, Eq)]
enum Owner {
    Bus(String),
    Device,
}

const RC_NAMES: [&str; 5] = [
    "RC channel 1 (roll)",
    "RC channel 2 (pitch)",
    "RC channel 3 (yaw)",
    "RC channel 4 (throttle)",
    "RC channel 5 (arm/kill)",
];

fn i2c_pins(bus: u8) -> Option<[(u8, &'static str); 2]> {
    match bus {
        1 => Some([(2, "SDA"), (3, "SCL")]),
        0 => Some([(0, "SDA"), (1, "SCL")]),
        _ => None,
    }
}

fn spi_pins(bus: u8, cs: u8) -> Result<Vec<(u8, String)>, String> {
    let (base, cs_pins): ([(u8, &str); 3], &[u8]) = match bus {
        0 => ([(9, "MISO"), (10, "MOSI"), (11, "SCLK")], &[8, 7]),
        1 => ([(19, "MISO"), (20, "MOSI"), (21, "SCLK")], &[18, 17, 16]),
        _ => {
            return Err(format!(
                "SPI bus {bus} is not on a Raspberry Pi 3's header (0 or 1)"
            ))
        }
    };
    let Some(cs_pin) = cs_pins.get(cs as usize) else {
        return Err(format!("SPI{bus} has no chip select {cs}"));
    };
    let mut v: Vec<_> = base
        .iter()
        .map(|(p, n)| (*p, format!("SPI{bus} {n}")))
        .collect();
    v.push((*cs_pin, format!("SPI{bus} CE{cs}")));
    Ok(v)
}

impl PinMap {
    /// Parses and validates; `origin` names the file in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<PinMap, PinMapError> {
        let map: PinMap = toml::from_str(text).map_err(|e| PinMapError {
            origin: origin.into(),
            problems: vec![e.message().to_string()],
        })?;
        map.validate(origin)?;
        Ok(map)
    }

    pub fn load(path: &Path) -> Result<PinMap, PinMapError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| PinMapError {
            origin: origin.clone(),
            problems: vec![format!("cannot read it: {e}")],
        })?;
        Self::from_toml(&text, &origin)
    }

    /// Every pin with its use and owner, in the order listed.
    fn uses(&self, problems: &mut Vec<String>) -> Vec<(u8, String, Owner)> {
        let mut uses = Vec::new();
        let i2c = |bus: u8,
                   who: &str,
                   uses: &mut Vec<(u8, String, Owner)>,
                   problems: &mut Vec<String>| {
            match i2c_pins(bus) {
            Some(pins) => uses.extend(pins.iter().map(|(p, n)| (*p, format!("I2C bus {bus} {n} ({who})"), Owner::Bus(format!("i2c{bus}"))))),
            None => problems.push(format!("I2C bus {bus} ({who}) is not on a Raspberry Pi 3's header (use 1, or 0 with dtparam=i2c_vc=on)")),
        }
        };
        // The bus lines are shared; each device's chip select is its own.
        let spi = |bus: u8,
                   cs: u8,
                   who: &str,
                   uses: &mut Vec<(u8, String, Owner)>,
                   problems: &mut Vec<String>| match spi_pins(bus, cs) {
            Ok(pins) => {
                let n = pins.len();
                uses.extend(pins.into_iter().enumerate().map(|(i, (p, name))| {
                    let owner = if i + 1 == n {
                        Owner::Device
                    } else {
                        Owner::Bus(format!("spi{bus}"))
                    };
                    (p, format!("{name} ({who})"), owner)
                }))
            }
            Err(e) => problems.push(format!("{e} ({who})")),
        };
        match self.imu.bus {
            ImuBusKind::I2c => {
                i2c(self.imu.i2c_bus, "IMU", &mut uses, problems);
                if !matches!(self.imu.address, 0x68 | 0x69) {
                    problems.push(format!(
                        "IMU address {:#04x}: an MPU-9250 answers at 0x68 or 0x69",
                        self.imu.address
                    ));
                }
            }
            ImuBusKind::Spi => spi(
                self.imu.spi_bus,
                self.imu.chip_select,
                "IMU",
                &mut uses,
                problems,
            ),
        }
        uses.extend(
            self.rc
                .pins
                .iter()
                .zip(RC_NAMES)
                .map(|(p, n)| (*p, n.to_string(), Owner::Device)),
        );
        uses.push((self.lidar.pin, "LIDAR".into(), Owner::Device));
        match &self.motors {
            MotorWiring::Gpio { pins } => uses.extend(
                pins.iter()
                    .enumerate()
                    .map(|(i, p)| (*p, format!("motor {}", i + 1), Owner::Device)),
            ),
            MotorWiring::Pca9685 {
                i2c_bus,
                address,
                channels,
                oe_pin,
            } => {
                i2c(*i2c_bus, "PCA9685", &mut uses, problems);
                if let Some(p) = oe_pin {
                    uses.push((*p, "PCA9685 OE".into(), Owner::Device));
                }
                for (i, c) in channels.iter().enumerate() {
                    if *c > 15 {
                        problems.push(format!(
                            "motor {}: PCA9685 channel {c} does not exist (0-15)",
                            i + 1
                        ));
                    }
                    if let Some(j) = channels[..i].iter().position(|d| d == c) {
                        problems.push(format!(
                            "PCA9685 channel {c} is used twice: motor {} and motor {}",
                            j + 1,
                            i + 1
                        ));
                    }
                }
                let imu_on_same_bus =
                    self.imu.bus == ImuBusKind::I2c && self.imu.i2c_bus == *i2c_bus;
                let taken: &[(u8, &str)] = if imu_on_same_bus {
                    &[(self.imu.address, "the MPU-9250"), (0x0C, "the AK8963")]
                } else {
                    &[]
                };
                if let Some((_, who)) = taken.iter().find(|(a, _)| a == address) {
                    problems.push(format!(
                        "PCA9685 address {address:#04x} is {who}'s on I2C bus {i2c_bus}"
                    ));
                }
            }
        }
        if let Some(b) = &self.battery {
            i2c(b.i2c_bus, "INA219", &mut uses, problems);
            if !(0x40..=0x4F).contains(&b.address) {
                problems.push(format!(
                    "INA219 address {:#04x}: it answers at 0x40..0x4F",
                    b.address
                ));
            }
            if let MotorWiring::Pca9685 {
                i2c_bus, address, ..
            } = &self.motors
            {
                if *i2c_bus == b.i2c_bus && *address == b.address {
                    problems.push(format!(
                        "INA219 address {address:#04x} is the PCA9685's on I2C bus {i2c_bus}: move the INA219's A0 jumper (0x41)"
                    ));
                }
            }
            if !(b.shunt_ohm.is_finite() && b.shunt_ohm > 0.0) {
                problems.push(format!(
                    "INA219 shunt_ohm = {}: it must be a positive resistance",
                    b.shunt_ohm
                ));
            }
        }
        if let Some(f) = &self.flow {
            spi(
                f.spi_bus,
                f.chip_select,
                "PMW3901 flow",
                &mut uses,
                problems,
            );
            if f.yaw_deg.rem_euclid(90) != 0 {
                problems.push(format!(
                    "flow yaw_deg = {}: use 0, 90, 180 or 270",
                    f.yaw_deg
                ));
            }
            if !(f.rad_per_count.is_finite() && f.rad_per_count > 0.0) {
                problems.push(format!(
                    "flow rad_per_count = {}: it must be positive",
                    f.rad_per_count
                ));
            }
            if !(10_000..=2_000_000).contains(&f.clock_hz) {
                problems.push(format!(
                    "flow clock_hz = {}: the PMW3901 takes up to 2 MHz",
                    f.clock_hz
                ));
            }
        }
        if let Some(g) = &self.gps {
            if g.on_header_uart() {
                uses.push((14, format!("UART TXD (GPS on {})", g.device), Owner::Device));
                uses.push((15, format!("UART RXD (GPS on {})", g.device), Owner::Device));
            }
            if !GPS_BAUDS.contains(&g.baud) {
                problems.push(format!("GPS baud = {}: use one of {GPS_BAUDS:?}", g.baud));
            }
            if !(g.rate_hz.is_finite() && (1.0..=20.0).contains(&g.rate_hz)) {
                problems.push(format!("GPS rate_hz = {}: use 1 to 20", g.rate_hz));
            }
        }
        uses
    }

    /// Checks every pin exists and none is claimed twice; all problems are reported at once.
    pub fn validate(&self, origin: &str) -> Result<(), PinMapError> {
        let mut problems = Vec::new();
        let uses = self.uses(&mut problems);
        for (p, what, _) in &uses {
            if *p > MAX_GPIO {
                problems.push(format!(
                    "GPIO {p} does not exist on a Raspberry Pi 3 (BCM 0-{MAX_GPIO}): {what}"
                ));
            }
        }
        for pin in 0..=u8::MAX {
            // Devices on one bus share its pins: keep the bus's first claim only.
            let mut claims: Vec<&(u8, String, Owner)> = Vec::new();
            for u in uses.iter().filter(|(p, _, _)| *p == pin) {
                if !(matches!(u.2, Owner::Bus(_)) && claims.iter().any(|c| c.2 == u.2)) {
                    claims.push(u);
                }
            }
            if claims.len() > 1 {
                let names: Vec<&str> = claims.iter().map(|c| c.1.as_str()).collect();
                let times = if claims.len() == 2 {
                    "twice".to_string()
                } else {
                    format!("{} times", claims.len())
                };
                problems.push(format!(
                    "GPIO {pin} is used {times}: {}",
                    names.join(" and ")
                ));
            }
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(PinMapError {
                origin: origin.into(),
                problems,
            })
        }
    }

    /// All GPIOs this map drives or reads directly (not the bus pins), for the glue.
    pub fn gpio_pins(&self) -> Vec<u8> {
        let mut v: Vec<u8> = self.rc.pins.to_vec();
        v.push(self.lidar.pin);
        match &self.motors {
            MotorWiring::Gpio { pins } => v.extend(pins),
            MotorWiring::Pca9685 { oe_pin, .. } => v.extend(oe_pin),
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The report's table 3, as written: GPIO 11 is both RC channel 5 and motor 4.
    pub const REPORT_TABLE_3: &str = r#"
        [imu]
        bus = "i2c"        # SDA 2, SCL 3
        [rc]
        pins = [17, 27, 22, 18, 11]
        [lidar]
        pin = 7
        [motors]
        driver = "gpio"
        pins = [10, 9, 25, 11]
    "#;

    #[test]
    fn the_reports_table_is_refused_naming_gpio_11() {
        let err = PinMap::from_toml(REPORT_TABLE_3, "report table 3").unwrap_err();
        assert_eq!(
            err.problems,
            vec!["GPIO 11 is used twice: RC channel 5 (arm/kill) and motor 4".to_string()],
            "{err}"
        );
        assert!(err
            .to_string()
            .starts_with("pin map report table 3: GPIO 11"));
    }

    #[test]
    fn the_shipped_example_is_valid() {
        let map = PinMap::from_toml(
            include_str!("../../../params/pi-pins.toml"),
            "params/pi-pins.toml",
        )
        .unwrap();
        assert_eq!(map.rc.pins[..4], [17, 27, 22, 18]);
        assert_eq!(map.lidar.pin, 7);
        assert!(matches!(
            map.motors,
            MotorWiring::Pca9685 {
                channels: [0, 1, 2, 3],
                ..
            }
        ));
        assert_eq!(map.battery.as_ref().map(|b| b.address), Some(0x41));
        let mut clash = map.clone();
        clash.battery.as_mut().unwrap().address = 0x40;
        let err = clash
            .validate("INA219 on the PCA9685")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("INA219 address 0x40 is the PCA9685's"),
            "{err}"
        );
        // The example's IMU on SPI0 CE0 takes the flow sensor's chip select...
        let mut spi = map.clone();
        spi.imu.bus = ImuBusKind::Spi;
        let err = spi.validate("example on SPI").unwrap_err().to_string();
        assert!(
            err.contains("GPIO 8 is used twice: SPI0 CE0 (IMU) and SPI0 CE0 (PMW3901 flow)"),
            "{err}"
        );
        // ...which moves to SPI1, sharing nothing but the rule.
        spi.flow.as_mut().unwrap().spi_bus = 1;
        spi.flow.as_mut().unwrap().chip_select = 2;
        spi.validate("example on SPI, flow on SPI1").unwrap();
    }

    #[test]
    fn flow_and_gps_entries_are_checked() {
        let map = PinMap::from_toml(
            include_str!("../../../params/pi-pins.toml"),
            "params/pi-pins.toml",
        )
        .unwrap();
        let flow = map.flow.clone().unwrap();
        assert_eq!(
            (flow.spi_bus, flow.chip_select, flow.clock_hz),
            (0, 0, 2_000_000)
        );
        assert_eq!(flow.rad_per_count, 0.002);
        let gps = map.gps.clone().unwrap();
        assert_eq!(
            (gps.device.as_str(), gps.baud, gps.rate_hz),
            ("/dev/serial0", 115_200, 5.0)
        );
        assert!(gps.on_header_uart());

        let mut bad = map.clone();
        bad.flow.as_mut().unwrap().chip_select = 1;
        bad.flow.as_mut().unwrap().yaw_deg = 45;
        bad.gps.as_mut().unwrap().baud = 100_000;
        bad.gps.as_mut().unwrap().rate_hz = 50.0;
        let err = bad.validate("t").unwrap_err().to_string();
        assert!(
            err.contains("GPIO 7 is used twice: LIDAR and SPI0 CE1 (PMW3901 flow)"),
            "{err}"
        );
        assert!(err.contains("flow yaw_deg = 45"), "{err}");
        assert!(err.contains("GPS baud = 100000"), "{err}");
        assert!(err.contains("GPS rate_hz = 50: use 1 to 20"), "{err}");

        // The header UART's pins are the GPS's; a USB receiver takes none.
        let mut clash = map.clone();
        clash.lidar.pin = 15;
        let err = clash.validate("t").unwrap_err().to_string();
        assert!(
            err.contains("GPIO 15 is used twice: LIDAR and UART RXD (GPS on /dev/serial0)"),
            "{err}"
        );
        clash.gps.as_mut().unwrap().device = "/dev/ttyACM0".into();
        clash.validate("t").unwrap();

        // Both are optional.
        let mut none = map.clone();
        none.flow = None;
        none.gps = None;
        none.validate("t").unwrap();
    }

    #[test]
    fn missing_pins_and_bus_conflicts_are_named() {
        let text = r#"
            [imu]
            bus = "spi"
            [rc]
            pins = [17, 27, 22, 18, 11]
            [lidar]
            pin = 30
            [motors]
            driver = "pca9685"
            channels = [0, 1, 1, 16]
        "#;
        let err = PinMap::from_toml(text, "t").unwrap_err();
        let all = err.to_string();
        assert!(
            all.contains("GPIO 30 does not exist on a Raspberry Pi 3 (BCM 0-27): LIDAR"),
            "{all}"
        );
        assert!(
            all.contains("GPIO 11 is used twice: SPI0 SCLK (IMU) and RC channel 5 (arm/kill)"),
            "{all}"
        );
        assert!(
            all.contains("PCA9685 channel 1 is used twice: motor 2 and motor 3"),
            "{all}"
        );
        assert!(all.contains("channel 16 does not exist"), "{all}");
    }

    #[test]
    fn devices_share_a_bus_but_not_an_address() {
        let ok = r#"
            [imu]
            bus = "i2c"
            [rc]
            pins = [17, 27, 22, 18, 23]
            [lidar]
            pin = 7
            [motors]
            driver = "pca9685"
            channels = [0, 1, 2, 3]
        "#;
        PinMap::from_toml(ok, "t").unwrap();
        let clash = ok.replace(
            "channels = [0, 1, 2, 3]",
            "channels = [0, 1, 2, 3]\naddress = 0x68",
        );
        let err = PinMap::from_toml(&clash, "t").unwrap_err();
        assert!(
            err.to_string()
                .contains("PCA9685 address 0x68 is the MPU-9250's"),
            "{err}"
        );
        // The SDA pin used for something else is a conflict.
        let err = PinMap::from_toml(&ok.replace("pin = 7", "pin = 2"), "t").unwrap_err();
        assert!(
            err.to_string()
                .contains("GPIO 2 is used twice: I2C bus 1 SDA (IMU) and LIDAR"),
            "{err}"
        );
    }

    #[test]
    fn unknown_keys_and_bus_names_are_refused() {
        let err = PinMap::from_toml("[imu]\nbus = \"usb\"\n", "t").unwrap_err();
        assert!(err.to_string().contains("usb"), "{err}");
        assert_eq!("SPI".parse::<ImuBusKind>(), Ok(ImuBusKind::Spi));
        assert!("can".parse::<ImuBusKind>().is_err());
    }
}
