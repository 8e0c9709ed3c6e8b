//! `--truth FILE`: the true state every 10 ms of simulated time, to check a flight log
//! against.

use anyhow::{Context, Result};
use sim_bridge::Sim;
use std::fs::File;
use std::io::{BufWriter, Write};

/// Simulated time between two rows of `--truth`, µs.
const TRUTH_PERIOD_US: u64 = 10_000;

/// The truth file being written: `t_us,qw,qx,qy,qz,n_m,e_m,d_m` (body→NED).
pub struct TruthCsv {
    w: BufWriter<File>,
    next_us: u64,
}

impl TruthCsv {
    /// Creates the file and writes its header.
    pub fn create(path: &std::path::Path) -> Result<TruthCsv> {
        let f = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
        let mut w = BufWriter::new(f);
        writeln!(w, "t_us,qw,qx,qy,qz,n_m,e_m,d_m")?;
        Ok(TruthCsv { w, next_us: 0 })
    }

    /// Writes a row when one is due.
    pub fn record(&mut self, sim: &Sim) -> Result<()> {
        if sim.time_us() < self.next_us {
            return Ok(());
        }
        self.next_us = sim.time_us() + TRUTH_PERIOD_US;
        let truth = sim.truth();
        let (q, p) = (truth.attitude.quaternion(), truth.pos_ned_m);
        writeln!(
            self.w,
            "{},{:.6},{:.6},{:.6},{:.6},{:.4},{:.4},{:.4}",
            sim.time_us(),
            q.w,
            q.i,
            q.j,
            q.k,
            p.x,
            p.y,
            p.z
        )
        .context("writing the truth file")
    }

    /// Flushes what is buffered.
    pub fn finish(mut self) -> Result<()> {
        self.w.flush().context("writing the truth file")
    }
}
