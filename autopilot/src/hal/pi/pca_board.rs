//! The PCA9685 with its optional OE line, over any `I2c` and output pin (rppal's on the
//! Pi, the emulated board's in SITL): when the off pulse cannot be written over I²C, OE
//! goes high and every output stops (the ESCs then see no signal and stop).

use crate::hal::pca9685::Pca9685Motors;
use crate::hal::{HalError, Motors};
use embedded_hal::digital::OutputPin;
use embedded_hal::i2c::I2c;

pub struct PcaBoard<I, P> {
    pub pca: Pca9685Motors<I>,
    pub oe: Option<P>,
}

impl<I: I2c, P: OutputPin> Motors for PcaBoard<I, P> {
    fn write_us(&mut self, pw_us: [f64; 4]) -> Result<(), HalError> {
        self.pca.write_us(pw_us)
    }

    fn off(&mut self) {
        let before = self.pca.errors();
        self.pca.off();
        // Two failed writes in `off` (it retries once): fall back to the OE line.
        if self.pca.errors() >= before + 2 {
            if let Some(oe) = self.oe.as_mut() {
                let _ = oe.set_high();
            }
        }
    }
}
