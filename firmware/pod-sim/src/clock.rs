//! Time: the host's CLOCK_MONOTONIC (the clock Python's `time.monotonic_ns()` reads, so truth logs and
//! host receive times compare directly), absolute sleeps on it, and the simulated pod clock.

/// Nanoseconds of CLOCK_MONOTONIC.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    debug_assert_eq!(rc, 0);
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// A timespec for a CLOCK_MONOTONIC instant or duration in nanoseconds.
pub fn timespec_of_ns(ns: u64) -> libc::timespec {
    libc::timespec {
        tv_sec: (ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (ns % 1_000_000_000) as libc::c_long,
    }
}

/// The pod's own microsecond clock: starts at 0 at boot and runs `ppm` parts per million fast
/// (t_pod = (t_true - t0) * (1 + ppm * 1e-6)), like a crystal off its nominal frequency.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PodClock {
    boot_ns: u64,
    rate: f64,
}

impl PodClock {
    /// A pod clock that booted at host time `boot_ns`, running `ppm` fast.
    pub fn new(boot_ns: u64, ppm: f64) -> Self {
        PodClock {
            boot_ns,
            rate: 1.0 + ppm * 1e-6,
        }
    }

    /// The host time the pod booted at.
    pub fn boot_ns(&self) -> u64 {
        self.boot_ns
    }

    /// The pod's clock reading (us) at host time `t_host_ns`.
    pub fn pod_us(&self, t_host_ns: u64) -> u64 {
        let since_boot_ns = t_host_ns.saturating_sub(self.boot_ns) as f64;
        (since_boot_ns * self.rate / 1000.0) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pod_clock_runs_fast_by_ppm() {
        let c = PodClock::new(5_000_000_000, 100.0);
        assert_eq!(c.pod_us(5_000_000_000), 0);
        // 10 s of host time is 10 s + 1 ms of pod time at +100 ppm.
        assert_eq!(c.pod_us(15_000_000_000), 10_001_000);
    }

    #[test]
    fn monotonic_advances() {
        let a = monotonic_ns();
        std::thread::sleep(std::time::Duration::from_millis(2));
        assert!(monotonic_ns() >= a + 2_000_000);
    }
}
