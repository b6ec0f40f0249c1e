//! Measures the IMU's real output data rate from its sample timestamps.
//!
//! Cheap IMUs run from an internal RC oscillator a few percent off nominal, and a wrong timestep is a
//! known cause of drift, so the pod measures the rate instead of trusting the configured one. Samples
//! are counted in whole periods: a gap (lost samples, a FIFO overflow) adds the periods it spans, and a
//! gap too long to count reliably starts a new measuring segment without losing what was measured.

/// Rate estimator settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateSettings {
    /// Configured output data rate, Hz: the first guess of the period.
    pub nominal_hz: f32,
    /// Time a segment must span before its rate is trusted, us.
    pub min_span_us: u64,
    /// Longest gap still counted in whole periods, us; longer gaps start a new segment.
    pub max_gap_us: u64,
}

impl RateSettings {
    /// Defaults for a nominal rate: trust after 1 s, count gaps up to 100 ms.
    pub fn for_nominal(nominal_hz: f32) -> Self {
        RateSettings {
            nominal_hz,
            min_span_us: 1_000_000,
            max_gap_us: 100_000,
        }
    }
}

/// Output-rate estimator over sample timestamps.
#[derive(Debug, Clone)]
pub struct RateEstimator {
    settings: RateSettings,
    segment_start_us: Option<u64>,
    last_us: u64,
    segment_periods: u64,
    // Finished segments, accumulated so a restart keeps the estimate.
    done_periods: u64,
    done_span_us: u64,
}

impl RateEstimator {
    /// An estimator that has seen no sample.
    pub fn new(settings: RateSettings) -> Self {
        RateEstimator {
            settings,
            segment_start_us: None,
            last_us: 0,
            segment_periods: 0,
            done_periods: 0,
            done_span_us: 0,
        }
    }

    /// The current period estimate, us (nominal until measured).
    pub fn period_us(&self) -> f32 {
        match self.measured_mhz() {
            Some(mhz) => 1e9 / mhz as f32,
            None => 1e6 / self.settings.nominal_hz,
        }
    }

    /// Feeds the timestamp of one sample; returns how many periods it is after the previous one
    /// (1 normally, more after a gap, 0 for the first sample of a segment).
    pub fn add_sample(&mut self, t_us: u64) -> u64 {
        let Some(_) = self.segment_start_us else {
            self.segment_start_us = Some(t_us);
            self.last_us = t_us;
            return 0;
        };
        if t_us <= self.last_us || t_us - self.last_us > self.settings.max_gap_us {
            self.close_segment();
            self.segment_start_us = Some(t_us);
            self.last_us = t_us;
            return 0;
        }
        let dt_us = (t_us - self.last_us) as f32;
        let periods = libm::roundf(dt_us / self.period_us()).max(1.0) as u64;
        self.segment_periods += periods;
        self.last_us = t_us;
        periods
    }

    fn close_segment(&mut self) {
        if let Some(start) = self.segment_start_us.take() {
            self.done_periods += self.segment_periods;
            self.done_span_us += self.last_us - start;
        }
        self.segment_periods = 0;
    }

    /// The measured rate in milli-Hz, `None` until enough time has been seen.
    pub fn measured_mhz(&self) -> Option<u32> {
        let (mut periods, mut span) = (self.done_periods, self.done_span_us);
        if let Some(start) = self.segment_start_us {
            periods += self.segment_periods;
            span += self.last_us - start;
        }
        if span < self.settings.min_span_us || periods == 0 {
            return None;
        }
        Some(((u128::from(periods) * 1_000_000_000) / u128::from(span)) as u32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jitter(i: u64) -> u64 {
        // Deterministic +-300 us pseudo-jitter.
        (i.wrapping_mul(2_654_435_761) >> 7) % 600
    }

    #[test]
    fn measures_an_off_nominal_rate_with_jitter_and_gaps() {
        let true_hz = 400.0 * (1.0 + 0.023); // RC oscillator 2.3 % fast
        let period_us = 1e6 / true_hz;
        let mut est = RateEstimator::new(RateSettings::for_nominal(400.0));
        assert_eq!(est.measured_mhz(), None);
        for i in 0..8000u64 {
            if (1000..1010).contains(&i) || (3000..3100).contains(&i) {
                continue; // 10 lost samples (counted), then a 250 ms gap (new segment)
            }
            let t = 1_000_000 + (i as f64 * period_us) as u64 + jitter(i);
            est.add_sample(t);
        }
        let mhz = est.measured_mhz().unwrap() as f64;
        assert!((mhz / 1000.0 - true_hz).abs() < 0.05, "{mhz}");
    }

    #[test]
    fn counts_gap_periods_and_restarts_on_backwards_time() {
        let mut est = RateEstimator::new(RateSettings::for_nominal(400.0));
        assert_eq!(est.add_sample(10_000), 0);
        assert_eq!(est.add_sample(12_500), 1);
        assert_eq!(est.add_sample(22_500), 4);
        assert_eq!(est.add_sample(5_000), 0);
        assert_eq!(est.add_sample(7_500), 1);
    }
}
