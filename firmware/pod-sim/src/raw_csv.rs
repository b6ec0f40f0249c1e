//! Raw IMU sample files (the contract's CSV: `t_s,gx_rps,gy_rps,gz_rps,ax_mps2,ay_mps2,az_mps2`,
//! sensor frame, accelerometer including gravity), and a motion source that replays one in real time.

use crate::geom::Vec3;
use crate::motion::{MotionSource, TrueImu};
use std::path::Path;

/// The header line a raw sample file must start with.
pub const RAW_CSV_HEADER: &str = "t_s,gx_rps,gy_rps,gz_rps,ax_mps2,ay_mps2,az_mps2";

/// One row of a raw sample file.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RawRow {
    /// Sample time (s), any origin.
    pub t_s: f64,
    /// Angular rate, sensor frame.
    pub gyr_sensor_rps: Vec3,
    /// Specific force, sensor frame.
    pub acc_sensor_mps2: Vec3,
}

/// Why a raw sample file could not be read.
#[derive(Debug)]
pub enum CsvError {
    /// The file could not be read.
    Io(std::io::Error),
    /// The first line is not [`RAW_CSV_HEADER`].
    BadHeader {
        /// The first line found.
        found: String,
    },
    /// A data line does not hold seven numbers.
    BadLine {
        /// 1-based line number.
        line: usize,
    },
    /// Time does not increase strictly.
    TimeNotIncreasing {
        /// 1-based line number.
        line: usize,
    },
    /// Fewer than two samples: no rate can be derived.
    TooFewSamples,
}

impl std::fmt::Display for CsvError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CsvError::Io(e) => write!(f, "cannot read raw sample file: {e}"),
            CsvError::BadHeader { found } => {
                write!(
                    f,
                    "raw sample file header is {found:?}, expected {RAW_CSV_HEADER:?}"
                )
            }
            CsvError::BadLine { line } => {
                write!(f, "raw sample file line {line}: expected 7 numbers")
            }
            CsvError::TimeNotIncreasing { line } => {
                write!(f, "raw sample file line {line}: t_s does not increase")
            }
            CsvError::TooFewSamples => write!(f, "raw sample file needs at least 2 samples"),
        }
    }
}

/// Parses a raw sample file's text.
pub fn parse_raw_csv(text: &str) -> Result<Vec<RawRow>, CsvError> {
    let mut lines = text.lines();
    let header = lines.next().unwrap_or("").trim();
    if header != RAW_CSV_HEADER {
        return Err(CsvError::BadHeader {
            found: header.to_string(),
        });
    }
    let mut rows: Vec<RawRow> = Vec::new();
    for (i, line) in lines.enumerate() {
        let line_no = i + 2;
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let mut values = [0.0f64; 7];
        let mut fields = line.split(',');
        for v in values.iter_mut() {
            let field = fields.next().ok_or(CsvError::BadLine { line: line_no })?;
            *v = field
                .trim()
                .parse()
                .map_err(|_| CsvError::BadLine { line: line_no })?;
        }
        if fields.next().is_some() || values.iter().any(|v| !v.is_finite()) {
            return Err(CsvError::BadLine { line: line_no });
        }
        if rows.last().is_some_and(|last| values[0] <= last.t_s) {
            return Err(CsvError::TimeNotIncreasing { line: line_no });
        }
        rows.push(RawRow {
            t_s: values[0],
            gyr_sensor_rps: [values[1], values[2], values[3]],
            acc_sensor_mps2: [values[4], values[5], values[6]],
        });
    }
    if rows.len() < 2 {
        return Err(CsvError::TooFewSamples);
    }
    Ok(rows)
}

/// Reads and parses a raw sample file.
pub fn read_raw_csv(path: &Path) -> Result<Vec<RawRow>, CsvError> {
    parse_raw_csv(&std::fs::read_to_string(path).map_err(CsvError::Io)?)
}

/// The median sample interval of a file (s): its IMU rate, robust to the odd dropped sample.
pub fn median_interval_s(rows: &[RawRow]) -> f64 {
    let mut dts: Vec<f64> = rows.windows(2).map(|w| w[1].t_s - w[0].t_s).collect();
    dts.sort_by(f64::total_cmp);
    dts[dts.len() / 2]
}

/// Replays a recording in a loop, interpolating linearly between its samples.
#[derive(Clone, Debug)]
pub struct CsvMotion {
    rows: Vec<RawRow>,
    cursor: usize,
}

impl CsvMotion {
    /// A source over `rows` (at least two, time increasing).
    pub fn new(rows: Vec<RawRow>) -> Self {
        CsvMotion { rows, cursor: 0 }
    }
}

impl MotionSource for CsvMotion {
    fn true_imu(&mut self, t_s: f64) -> TrueImu {
        let t0 = self.rows[0].t_s;
        let duration_s = self.rows[self.rows.len() - 1].t_s - t0;
        let t = t0 + t_s.rem_euclid(duration_s);
        if self.rows[self.cursor].t_s > t {
            self.cursor = 0;
        }
        while self.cursor + 2 < self.rows.len() && self.rows[self.cursor + 1].t_s <= t {
            self.cursor += 1;
        }
        let (a, b) = (&self.rows[self.cursor], &self.rows[self.cursor + 1]);
        let w = ((t - a.t_s) / (b.t_s - a.t_s)).clamp(0.0, 1.0);
        let lerp = |x: &Vec3, y: &Vec3| [0, 1, 2].map(|i| x[i] + w * (y[i] - x[i]));
        TrueImu {
            gyr_sensor_rps: lerp(&a.gyr_sensor_rps, &b.gyr_sensor_rps),
            acc_sensor_mps2: lerp(&a.acc_sensor_mps2, &b.acc_sensor_mps2),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_rejects() {
        let good = format!("{RAW_CSV_HEADER}\n0.0,1,2,3,4,5,6\n0.01,1,2,3,4,5,7\n");
        let rows = parse_raw_csv(&good).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[1].acc_sensor_mps2, [4.0, 5.0, 7.0]);
        assert!(matches!(
            parse_raw_csv("t,a\n"),
            Err(CsvError::BadHeader { .. })
        ));
        let short = format!("{RAW_CSV_HEADER}\n0.0,1,2,3,4,5\n0.1,1,2,3,4,5,6\n");
        assert!(matches!(
            parse_raw_csv(&short),
            Err(CsvError::BadLine { line: 2 })
        ));
        let back = format!("{RAW_CSV_HEADER}\n0.1,1,2,3,4,5,6\n0.1,1,2,3,4,5,6\n");
        assert!(matches!(
            parse_raw_csv(&back),
            Err(CsvError::TimeNotIncreasing { line: 3 })
        ));
    }

    #[test]
    fn replay_interpolates_and_loops() {
        let text = format!("{RAW_CSV_HEADER}\n1.0,0,0,0,0,0,0\n2.0,2,0,0,0,0,10\n");
        let mut m = CsvMotion::new(parse_raw_csv(&text).unwrap());
        assert!((m.true_imu(0.25).gyr_sensor_rps[0] - 0.5).abs() < 1e-12);
        assert!((m.true_imu(1.5).acc_sensor_mps2[2] - 5.0).abs() < 1e-12);
    }
}
