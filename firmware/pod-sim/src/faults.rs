//! Fault injection on the pod-to-host link, seeded: lost reports, corrupted bytes, burst delays and a
//! USB-like random send delay. Corruption is applied after the CRC is computed, as a noisy link would.

use crate::rng::SimRng;

/// Length of a burst delay (ns): 15..25 ms, like a host that stalls its USB polling for a moment.
pub const BURST_DELAY_MIN_NS: u64 = 15_000_000;
/// Upper end of a burst delay (ns).
pub const BURST_DELAY_MAX_NS: u64 = 25_000_000;

/// Fault probabilities and the jitter range.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct FaultSettings {
    /// Probability a report is lost on the link (not counted by the pod).
    pub drop_prob: f64,
    /// Probability a report arrives with flipped bytes.
    pub corrupt_prob: f64,
    /// Probability a report is held back by a burst delay.
    pub delay_prob: f64,
    /// Maximum random send delay (us), uniform in [0, jitter_us].
    pub jitter_us: f64,
}

/// What happens to one report on the link.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fate {
    /// Lost: never sent.
    Lost,
    /// Sent `delay_ns` after it was generated (at the earliest), with `corrupted` bytes flipped.
    Sent {
        /// Extra delay before sending.
        delay_ns: u64,
        /// Whether bytes were flipped.
        corrupted: bool,
    },
}

/// The seeded fault injector.
#[derive(Clone, Debug)]
pub struct FaultInjector {
    settings: FaultSettings,
    rng: SimRng,
}

impl FaultInjector {
    /// An injector drawing from stream 2 of `seed`.
    pub fn new(settings: FaultSettings, seed: u64) -> Self {
        FaultInjector {
            settings,
            rng: SimRng::new(seed, 2),
        }
    }

    /// Decides the fate of `report`, flipping 1 to 3 of its bytes when it is corrupted.
    pub fn apply(&mut self, report: &mut [u8; 64]) -> Fate {
        // Draw every decision for every report, so one fault's rate does not change another's sequence.
        let lost = self.rng.chance(self.settings.drop_prob);
        let corrupted = self.rng.chance(self.settings.corrupt_prob);
        let burst = self.rng.chance(self.settings.delay_prob);
        let jitter_ns = (self.rng.uniform() * self.settings.jitter_us * 1000.0) as u64;
        let burst_ns = (self
            .rng
            .uniform_range(BURST_DELAY_MIN_NS as f64, BURST_DELAY_MAX_NS as f64))
            as u64;
        if lost {
            return Fate::Lost;
        }
        if corrupted {
            // 1 to 3 distinct bytes, each XORed with a non-zero value, so the report always changes.
            let flips = 1 + self.rng.below(3);
            let first = self.rng.below(report.len());
            for k in 0..flips {
                let at = (first + k * 21) % report.len();
                report[at] ^= 1 + self.rng.below(255) as u8;
            }
        }
        Fate::Sent {
            delay_ns: jitter_ns + if burst { burst_ns } else { 0 },
            corrupted,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn crc_ok(r: &[u8; 64]) -> bool {
        pod_core::protocol::crc16(&r[..62]) == u16::from_le_bytes([r[62], r[63]])
    }

    #[test]
    fn rates_are_honoured() {
        let settings = FaultSettings {
            drop_prob: 0.05,
            corrupt_prob: 0.1,
            delay_prob: 0.02,
            jitter_us: 500.0,
        };
        let mut inj = FaultInjector::new(settings, 42);
        let n = 100_000;
        let (mut lost, mut corrupted, mut bursts, mut bad_crc) = (0usize, 0usize, 0usize, 0usize);
        let mut max_jitter_ns = 0;
        for seq in 0..n {
            let mut report = [0u8; 64];
            report[0] = 1;
            report[4..8].copy_from_slice(&(seq as u32).to_le_bytes());
            pod_core::protocol::seal(&mut report);
            match inj.apply(&mut report) {
                Fate::Lost => lost += 1,
                Fate::Sent {
                    delay_ns,
                    corrupted: c,
                } => {
                    corrupted += c as usize;
                    bad_crc += !crc_ok(&report) as usize;
                    if delay_ns >= BURST_DELAY_MIN_NS {
                        bursts += 1;
                    } else {
                        max_jitter_ns = max_jitter_ns.max(delay_ns);
                    }
                }
            }
        }
        let sent = n - lost;
        // Binomial 4-sigma bounds.
        let within = |count: usize, trials: usize, p: f64| {
            let mean = trials as f64 * p;
            (count as f64 - mean).abs() < 4.0 * (mean * (1.0 - p)).sqrt()
        };
        assert!(within(lost, n, 0.05), "lost {lost}");
        assert!(within(corrupted, sent, 0.1), "corrupted {corrupted}");
        assert!(within(bursts, sent, 0.02), "bursts {bursts}");
        // Every corrupted report fails its CRC, bar the rare 2^-16 collision of a multi-byte flip.
        assert!(
            bad_crc <= corrupted && bad_crc + 3 >= corrupted,
            "{bad_crc} of {corrupted}"
        );
        assert!(
            max_jitter_ns <= 500_000 && max_jitter_ns > 490_000,
            "{max_jitter_ns}"
        );
    }

    #[test]
    fn no_faults_by_default() {
        let mut inj = FaultInjector::new(FaultSettings::default(), 1);
        let mut r = [7u8; 64];
        assert_eq!(
            inj.apply(&mut r),
            Fate::Sent {
                delay_ns: 0,
                corrupted: false
            }
        );
        assert_eq!(r, [7u8; 64]);
    }
}
