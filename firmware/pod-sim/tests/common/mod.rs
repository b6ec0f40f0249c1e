//! Test helpers: a real `pod-sim` child process and a host side speaking the serial framing over TCP.
#![allow(dead_code)]

use pod_core::framing::{encode_frame, Channel, FrameDecoder, MAX_FRAME_LEN};
use pod_core::protocol::crc16;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A running simulator, killed on drop.
pub struct SimProcess {
    pub child: Child,
    pub port: u16,
}

impl SimProcess {
    /// Starts `pod-sim --port 0 ARGS...` and reads its LISTENING line.
    pub fn start(args: &[&str]) -> SimProcess {
        let mut child = Command::new(env!("CARGO_BIN_EXE_pod-sim"))
            .args(["--port", "0"])
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn pod-sim");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        let port = line
            .strip_prefix("LISTENING ")
            .and_then(|p| p.trim().parse().ok());
        let port = port.unwrap_or_else(|| panic!("first line was {line:?}"));
        SimProcess { child, port }
    }

    pub fn connect(&self) -> Host {
        Host::connect(self.port)
    }
}

impl Drop for SimProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A 64-byte report with a good CRC.
pub fn crc_ok(r: &[u8]) -> bool {
    r.len() == 64 && crc16(&r[..62]) == u16::from_le_bytes([r[62], r[63]])
}

pub fn seq_of(r: &[u8]) -> u32 {
    u32::from_le_bytes(r[4..8].try_into().unwrap())
}

pub fn t_pod_us_of(r: &[u8]) -> u64 {
    u64::from_le_bytes(r[8..16].try_into().unwrap())
}

pub fn dropped_count_of(r: &[u8]) -> u16 {
    u16::from_le_bytes(r[58..60].try_into().unwrap())
}

/// One received input report and when it arrived.
pub struct Received {
    pub report: [u8; 64],
    pub t_host_ns: u64,
}

/// The host end of a simulator link.
pub struct Host {
    pub stream: TcpStream,
    decoder: FrameDecoder,
    pub inputs: Vec<Received>,
    features: Vec<[u8; 64]>,
    pub closed: bool,
}

fn monotonic_ns() -> u64 {
    pod_sim::clock::monotonic_ns()
}

impl Host {
    pub fn connect(port: u16) -> Host {
        let stream = TcpStream::connect(("127.0.0.1", port)).expect("connect to pod-sim");
        stream
            .set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        Host {
            stream,
            decoder: FrameDecoder::new(),
            inputs: Vec::new(),
            features: Vec::new(),
            closed: false,
        }
    }

    pub fn bad_frame_count(&self) -> u32 {
        self.decoder.bad_frame_count
    }

    /// Reads what arrived for up to `for_ms`; stops early when the pod closes the link.
    pub fn pump(&mut self, for_ms: u64) {
        let end = Instant::now() + Duration::from_millis(for_ms);
        let mut buf = [0u8; 4096];
        while Instant::now() < end && !self.closed {
            match self.stream.read(&mut buf) {
                Ok(0) => self.closed = true,
                Ok(n) => {
                    let now = monotonic_ns();
                    let (inputs, features) = (&mut self.inputs, &mut self.features);
                    self.decoder.feed(&buf[..n], |f| {
                        let mut report = [0u8; 64];
                        if f.body().len() == 64 {
                            report.copy_from_slice(f.body());
                        }
                        match f.channel {
                            Channel::Input => inputs.push(Received {
                                report,
                                t_host_ns: now,
                            }),
                            Channel::Feature => features.push(report),
                            _ => {}
                        }
                    });
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(_) => self.closed = true,
            }
        }
    }

    fn send(&mut self, channel: Channel, body: &[u8]) {
        let mut frame = [0u8; MAX_FRAME_LEN];
        let n = encode_frame(channel, body, &mut frame).unwrap();
        self.stream.write_all(&frame[..n]).unwrap();
    }

    /// GET_FEATURE round trip.
    pub fn get_feature(&mut self, report_id: u8) -> [u8; 64] {
        self.features.clear();
        self.send(Channel::GetFeature, &[report_id]);
        let end = Instant::now() + Duration::from_secs(5);
        while self.features.is_empty() && Instant::now() < end && !self.closed {
            self.pump(20);
        }
        *self.features.first().expect("pod answered GET_FEATURE")
    }

    /// SET_FEATURE of a COMMAND report built from `command`, `token` and `args` (CRC added).
    pub fn command(&mut self, command: u8, token: u8, args: &[u8]) {
        let mut r = [0u8; 64];
        r[0] = 0x03;
        r[1] = command;
        r[2] = token;
        r[3..3 + args.len()].copy_from_slice(args);
        let crc = crc16(&r[..62]);
        r[62..64].copy_from_slice(&crc.to_le_bytes());
        self.send(Channel::SetFeature, &r);
    }
}

/// Polls `f` every 50 ms for up to `timeout` until it returns Some.
pub fn wait_for<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let end = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if Instant::now() >= end {
            return None;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}
