//! MPU-9250 and AK8963 register maps, shared by the driver (`mpu9250`) and the bus
//! transports (`bus`), so neither imports the other.

/// MPU-9250 registers and bits used here.
pub mod reg {
    pub const SMPLRT_DIV: u8 = 0x19;
    pub const CONFIG: u8 = 0x1A;
    pub const GYRO_CONFIG: u8 = 0x1B;
    pub const ACCEL_CONFIG: u8 = 0x1C;
    pub const ACCEL_CONFIG2: u8 = 0x1D;
    pub const I2C_MST_CTRL: u8 = 0x24;
    pub const I2C_SLV0_ADDR: u8 = 0x25;
    pub const I2C_SLV0_REG: u8 = 0x26;
    pub const I2C_SLV0_CTRL: u8 = 0x27;
    pub const I2C_SLV4_ADDR: u8 = 0x31;
    pub const I2C_SLV4_REG: u8 = 0x32;
    pub const I2C_SLV4_DO: u8 = 0x33;
    pub const I2C_SLV4_CTRL: u8 = 0x34;
    pub const I2C_SLV4_DI: u8 = 0x35;
    pub const I2C_MST_STATUS: u8 = 0x36;
    pub const INT_PIN_CFG: u8 = 0x37;
    pub const INT_ENABLE: u8 = 0x38;
    pub const ACCEL_XOUT_H: u8 = 0x3B;
    pub const EXT_SENS_DATA_00: u8 = 0x49;
    pub const USER_CTRL: u8 = 0x6A;
    pub const PWR_MGMT_1: u8 = 0x6B;
    pub const PWR_MGMT_2: u8 = 0x6C;
    pub const WHO_AM_I: u8 = 0x75;

    pub const BYPASS_EN: u8 = 0x02;
    pub const RAW_RDY_EN: u8 = 0x01;
    pub const H_RESET: u8 = 0x80;
    /// CLKSEL = 1: the gyro PLL when ready, else the internal oscillator.
    pub const CLK_AUTO: u8 = 0x01;
    pub const I2C_IF_DIS: u8 = 0x10;
    pub const I2C_MST_EN: u8 = 0x20;
    pub const I2C_MST_400KHZ: u8 = 0x0D;
    pub const I2C_SLV_EN: u8 = 0x80;
    pub const I2C_READ: u8 = 0x80;
    pub const I2C_SLV4_DONE: u8 = 0x40;
    pub const I2C_SLV4_NACK: u8 = 0x10;
    /// SPI: the first byte's top bit asks for a read.
    pub const SPI_READ: u8 = 0x80;

    pub const WHO_AM_I_MPU9250: u8 = 0x71;
    /// The MPU-9255 is register-compatible and sold on the same boards.
    pub const WHO_AM_I_MPU9255: u8 = 0x73;
}

/// AK8963 registers and bits.
pub mod ak {
    pub const ADDRESS: u8 = 0x0C;
    pub const WIA: u8 = 0x00;
    pub const ST1: u8 = 0x02;
    pub const CNTL1: u8 = 0x0A;
    pub const ASAX: u8 = 0x10;

    pub const WIA_VALUE: u8 = 0x48;
    pub const DRDY: u8 = 0x01;
    /// ST2: the field exceeded the sensor's range (|B| > 4912 µT): the sample is invalid.
    pub const HOFL: u8 = 0x08;
    pub const POWER_DOWN: u8 = 0x00;
    pub const FUSE_ROM: u8 = 0x0F;
    /// 16-bit output (BIT = 1), continuous measurement mode 2 (100 Hz).
    pub const CONTINUOUS_100HZ_16BIT: u8 = 0x16;
    /// µT per LSB in 16-bit mode.
    pub const UT_PER_LSB: f64 = 0.15;
}
