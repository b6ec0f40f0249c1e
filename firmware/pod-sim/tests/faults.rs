//! Fault injection seen from the host over a real socket: loss, corruption, burst delays, disconnect.

mod common;

use common::*;

/// Binomial 4-sigma check of `count` events in `trials` at probability `p`.
fn plausible(count: usize, trials: usize, p: f64) -> bool {
    let mean = trials as f64 * p;
    (count as f64 - mean).abs() <= 4.0 * (mean * (1.0 - p)).sqrt() + 1.0
}

#[test]
fn lost_and_corrupted_reports_come_at_the_set_rates() {
    let sim = SimProcess::start(&[
        "--drop-prob",
        "0.1",
        "--corrupt-prob",
        "0.15",
        "--seed",
        "11",
    ]);
    let mut host = sim.connect();
    host.pump(3000);
    let good: Vec<&[u8; 64]> = host
        .inputs
        .iter()
        .map(|r| &r.report)
        .filter(|r| crc_ok(*r))
        .collect();
    let corrupted = host.inputs.len() - good.len();
    let first = seq_of(good[0]);
    let last = seq_of(good[good.len() - 1]);
    let generated = (last - first + 1) as usize;
    // Every generated report is received intact, received corrupted, or lost.
    let lost = generated.saturating_sub(host.inputs.len());
    assert!(generated > 300, "{generated}");
    assert!(
        plausible(lost, generated, 0.1),
        "lost {lost} of {generated}"
    );
    assert!(
        plausible(corrupted, generated - lost, 0.15),
        "corrupted {corrupted} of {}",
        generated - lost
    );
    // Link losses are not the pod's drops: its counter (which counted the reports generated before the
    // host connected) does not move.
    assert!(good
        .iter()
        .all(|r| dropped_count_of(*r) == dropped_count_of(good[0])));
    // Corruption flips report bytes inside a well-formed frame: the framing itself stays intact.
    assert_eq!(host.bad_frame_count(), 0);
}

#[test]
fn burst_delays_hold_reports_back_about_20_ms_and_keep_their_order() {
    let dir = std::env::temp_dir().join(format!("pod-sim-delay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let log = dir.join("truth.csv");
    let sim = SimProcess::start(&[
        "--delay-prob",
        "0.05",
        "--seed",
        "5",
        "--truth-log",
        log.to_str().unwrap(),
    ]);
    let mut host = sim.connect();
    host.pump(3000);
    drop(sim);
    let text = std::fs::read_to_string(&log).unwrap();
    let t_sample_ns: Vec<u64> = text
        .lines()
        .skip(1)
        .map(|l| l.rsplit(',').next().unwrap().parse().unwrap())
        .collect();
    let seqs: Vec<u32> = host.inputs.iter().map(|r| seq_of(&r.report)).collect();
    assert!(
        seqs.windows(2).all(|w| w[1] == w[0] + 1),
        "delays never reorder or lose reports"
    );
    let late = host
        .inputs
        .iter()
        .filter(|r| r.t_host_ns - t_sample_ns[seq_of(&r.report) as usize] >= 14_000_000);
    // A burst delays its own report ~20 ms and the few queued behind it.
    let late_count = late.count();
    assert!(
        late_count >= 10,
        "{late_count} of {} reports late",
        seqs.len()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn disconnects_once_and_keeps_running() {
    let sim = SimProcess::start(&["--disconnect-after-s", "0.5"]);
    let mut host = sim.connect();
    host.pump(3000);
    assert!(host.closed, "the pod dropped the connection");
    let last = seq_of(&host.inputs.last().unwrap().report);
    assert!(
        (60..=140).contains(&host.inputs.len()),
        "about 0.5 s of reports, got {}",
        host.inputs.len()
    );
    let mut again = sim.connect();
    again.pump(1500);
    assert!(!again.closed, "only one disconnect");
    assert!(
        seq_of(&again.inputs[0].report) > last,
        "the pod kept counting"
    );
}

#[test]
fn i2c_errors_are_flagged_counted_and_recovered_from() {
    let sim = SimProcess::start(&["--i2c-error-prob", "0.01", "--seed", "2"]);
    let mut host = sim.connect();
    host.pump(1500);
    let info = pod_core::protocol::InfoReport::decode(&host.get_feature(0x02)).unwrap();
    assert!(info.i2c_error_count >= 2, "{info:?}");
    assert!(
        info.imu_reinit_count >= 1,
        "re-initialised after the errors: {info:?}"
    );
    let flagged = host
        .inputs
        .iter()
        .filter(|r| r.report[2] & (1 << 2) != 0)
        .count();
    assert!(flagged >= 1, "IMU_ERROR flag on the reports after an error");
    // The stream carries on: reports keep coming after the errors.
    let n = host.inputs.len();
    host.pump(300);
    assert!(host.inputs.len() > n);
}
