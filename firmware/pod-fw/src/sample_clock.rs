//! Pod-clock timestamps for FIFO samples, which carry no usable time of their own.
//!
//! The IMU task polls the FIFO; every sample it finds was taken before the read finished (`upper_us`),
//! and after a read that emptied the FIFO, every new sample was taken after that read began. And
//! consecutive samples are one chip period apart. So each sample is stamped one period after the
//! previous one, with the period the long-run slope of read times over sample counts, and the newest
//! stamp of a read kept on the lower envelope of "a sample cannot be after its read": pulled down
//! when it lands after the read, leaked slowly upward otherwise so it keeps touching that bound, and
//! pushed up when it lands before the previous read began (the period estimate was short).
//! The poll period is not a divisor of the sample period, so the phase sweeps and every few dozen
//! milliseconds some read comes right after a sample. Fixed point: 1/1024 us.
//!
//! No dependencies, so `firmware/build.sh` runs its tests on the host with `rustc --test`.

/// Fixed-point scale: 1/1024 us.
const Q: u64 = 1024;
/// Upward leak of the newest stamp per poll: 1 us, so a period up to 0.1 % short is still followed
/// at 1 kHz polling; between envelope touches (tens of ms) the stamps wander by tens of us at most.
const LEAK_Q: u64 = Q;
/// Samples before the measured period replaces the nominal one (1 s at 400 Hz).
const MIN_PERIOD_SPAN_SAMPLES: u64 = 400;
/// A correction larger than this means samples went missing uncounted: start a new run.
const MAX_CORRECTION_US: u64 = 20_000;

/// Timestamps one run of contiguous FIFO samples; `restart` after anything that loses samples.
#[derive(Debug, Clone)]
pub struct SampleClock {
    nominal_period_q: u64,
    period_q: u64,
    /// Samples stamped in this run.
    count: u64,
    /// First read of the run: (upper bound in us, index of its newest sample).
    first_read: Option<(u64, u64)>,
    /// Stamp of the newest sample so far (kept across runs: pod time never goes back).
    last_q: u64,
    /// Start of the previous read if it emptied the FIFO: a lower bound for the next samples.
    drained_read_start_us: Option<u64>,
}

impl SampleClock {
    /// A clock for a chip configured at `nominal_hz`.
    pub fn new(nominal_hz: f32) -> Self {
        let nominal_period_q = (1e6 / nominal_hz * Q as f32) as u64;
        SampleClock {
            nominal_period_q,
            period_q: nominal_period_q,
            count: 0,
            first_read: None,
            last_q: 0,
            drained_read_start_us: None,
        }
    }

    /// Forget the run (after a FIFO overflow or an IMU re-init); the next read starts a new one.
    pub fn restart(&mut self) {
        self.count = 0;
        self.first_read = None;
        self.period_q = self.nominal_period_q;
        self.drained_read_start_us = None;
    }

    /// Timestamps for `out.len()` samples read from the FIFO between `read_start_us` and `upper_us`
    /// (pod clock, us), oldest first; `drained` says the read emptied the FIFO. Stamps strictly
    /// increase, also across runs.
    pub fn stamp(&mut self, read_start_us: u64, upper_us: u64, drained: bool, out: &mut [u64]) {
        let n = out.len() as u64;
        let lower_us = self.drained_read_start_us;
        self.drained_read_start_us = drained.then_some(read_start_us);
        if n == 0 {
            return;
        }
        let upper_q = upper_us * Q;
        let newest = self.count + n - 1;
        let newest_q = match self.first_read {
            None => {
                self.first_read = Some((upper_us, newest));
                upper_q
            }
            Some((first_us, first_index)) => {
                if newest - first_index >= MIN_PERIOD_SPAN_SAMPLES && upper_us > first_us {
                    self.period_q = (upper_us - first_us) * Q / (newest - first_index);
                }
                let predicted_q = self.last_q + n * self.period_q;
                if predicted_q > upper_q + MAX_CORRECTION_US * Q
                    || predicted_q + MAX_CORRECTION_US * Q < upper_q
                {
                    self.restart();
                    return self.stamp(read_start_us, upper_us, drained, out);
                }
                let lower_q = lower_us.map_or(0, |us| us * Q);
                if predicted_q > upper_q {
                    upper_q
                } else {
                    (predicted_q + LEAK_Q).max(lower_q).min(upper_q)
                }
            }
        };
        let mut previous_q = self.last_q;
        for (i, t) in out.iter_mut().enumerate() {
            let back_q = (n - 1 - i as u64) * self.period_q;
            let t_q = newest_q.saturating_sub(back_q).max(previous_q + Q);
            *t = t_q / Q;
            previous_q = t_q;
        }
        self.last_q = previous_q;
        self.count += n;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Simulates a chip at `period_us` (true sample k at `phase_us + k * period_us`) read every
    /// `poll_us` with `latency_us` of read time; returns (true, stamped) times.
    fn run(
        period_us: f64,
        phase_us: f64,
        poll_us: f64,
        latency_us: f64,
        polls: usize,
    ) -> Vec<(f64, u64)> {
        let mut clock = SampleClock::new(400.0);
        let mut taken = 0u64;
        let mut result = Vec::new();
        for p in 1..=polls {
            let read_done = p as f64 * poll_us + 1_000_000.0;
            let read_start = read_done - latency_us;
            let mut fresh = Vec::new();
            while phase_us + 1_000_000.0 + taken as f64 * period_us <= read_start {
                fresh.push(phase_us + 1_000_000.0 + taken as f64 * period_us);
                taken += 1;
            }
            let mut stamps = vec![0u64; fresh.len()];
            clock.stamp(read_start as u64, read_done as u64, true, &mut stamps);
            result.extend(fresh.into_iter().zip(stamps));
        }
        result
    }

    #[test]
    fn stamps_converge_to_the_true_times_within_the_read_latency() {
        // A chip 2 % slow or fast (its RC oscillator), read every 997 us with 300 us of read time.
        for rate_error in [1.02, 0.98] {
            let samples = run(2500.0 * rate_error, 123.0, 997.0, 300.0, 30_000);
            let settled = &samples[samples.len() / 2..];
            let mut worst: f64 = 0.0;
            for &(truth, stamp) in settled {
                let error = stamp as f64 - truth;
                assert!(
                    (0.0..=420.0).contains(&error),
                    "stamp {stamp} truth {truth} error {error}"
                );
                worst = worst.max(error);
            }
            std::println!(
                "rate x{rate_error}: worst stamp error {worst:.0} us (read latency 300 us)"
            );
        }
    }

    #[test]
    fn stamps_are_strictly_increasing_and_one_period_apart_once_settled() {
        let samples = run(2500.0, 0.0, 997.0, 200.0, 20_000);
        for pair in samples.windows(2) {
            assert!(pair[1].1 > pair[0].1);
        }
        let settled = &samples[samples.len() / 2..];
        for pair in settled.windows(2) {
            let step = pair[1].1 as f64 - pair[0].1 as f64;
            assert!((step - 2500.0).abs() <= 40.0, "step {step}");
        }
    }

    #[test]
    fn a_restart_follows_a_jump() {
        let mut clock = SampleClock::new(400.0);
        let mut out = [0u64; 4];
        clock.stamp(9_900, 10_000, true, &mut out);
        assert_eq!(out, [2500, 5000, 7500, 10_000]);
        // After a re-init the chip starts a fresh run much later.
        clock.restart();
        let mut out = [0u64; 1];
        clock.stamp(999_900, 1_000_000, true, &mut out);
        assert_eq!(out, [1_000_000]);
    }

    #[test]
    fn uncounted_loss_restarts_the_run_instead_of_bending_time() {
        let mut clock = SampleClock::new(400.0);
        let mut out = [0u64; 1];
        for k in 1..=10u64 {
            clock.stamp(k * 2500 - 100, k * 2500, true, &mut out);
        }
        // One read reports 100 samples by 27.5 ms, far more than fit: a new run anchored at the read.
        let mut many = [0u64; 100];
        clock.stamp(27_400, 27_500, true, &mut many);
        assert_eq!(many[99], 27_500);
        assert!(many.windows(2).all(|w| w[1] > w[0]));
    }
}
