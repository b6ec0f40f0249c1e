//! The simulator's host link: a TCP listener on 127.0.0.1 with at most one host connection, speaking
//! the serial framing of PROTOCOL.md. Like a USB cable, a new connection replaces the old one and starts
//! a fresh byte stream. Input reports wait in a send queue until their due time (jitter, burst delays);
//! a host that stops reading fills the queue, and then the pod drops and counts reports (back-pressure).

use pod_core::framing::{encode_frame, Channel, FrameDecoder, MAX_FRAME_LEN};
use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::os::fd::AsRawFd;

/// Reports that may wait in the send queue before the pod counts new ones as dropped.
pub const SEND_QUEUE_LIMIT: usize = 64;
/// Unsent bytes the link buffers beyond the kernel's socket buffer before it counts as back-pressure.
pub const TX_BUFFER_LIMIT: usize = 16 * 1024;

/// A frame the host sent.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum HostRequest {
    /// GET_FEATURE: the host wants this feature report.
    GetFeature(u8),
    /// SET_FEATURE: a 64-byte feature report (COMMAND).
    SetFeature([u8; 64]),
}

struct Connection {
    stream: TcpStream,
    decoder: FrameDecoder,
    tx: Vec<u8>,
    connected_ns: u64,
}

/// The listener and the current host connection.
pub struct Link {
    listener: TcpListener,
    conn: Option<Connection>,
    /// (due time ns, report) in send order; due times never decrease (a USB endpoint keeps order).
    queue: VecDeque<(u64, [u8; 64])>,
    /// Connections accepted so far.
    pub connections_accepted: u64,
}

impl Link {
    /// Listens on 127.0.0.1:`port` (0 = any free port).
    pub fn bind(port: u16) -> std::io::Result<Self> {
        // std sets SO_REUSEADDR on Unix, so a restarted pod can take its port back at once.
        let listener = TcpListener::bind(("127.0.0.1", port))?;
        listener.set_nonblocking(true)?;
        Ok(Link {
            listener,
            conn: None,
            queue: VecDeque::new(),
            connections_accepted: 0,
        })
    }

    /// The port listened on.
    pub fn port(&self) -> u16 {
        self.listener.local_addr().map(|a| a.port()).unwrap_or(0)
    }

    /// Whether a host is connected.
    pub fn has_host(&self) -> bool {
        self.conn.is_some()
    }

    /// When the current host connected (CLOCK_MONOTONIC ns).
    pub fn connected_ns(&self) -> Option<u64> {
        self.conn.as_ref().map(|c| c.connected_ns)
    }

    /// Whether the link can take another report now (a host is there and is keeping up).
    pub fn can_take_report(&self) -> bool {
        self.conn
            .as_ref()
            .is_some_and(|c| c.tx.len() < TX_BUFFER_LIMIT)
            && self.queue.len() < SEND_QUEUE_LIMIT
    }

    /// Queues an input report to go out at `due_ns` at the earliest, after everything queued before it.
    pub fn enqueue_report(&mut self, due_ns: u64, report: [u8; 64]) {
        let due_ns = self
            .queue
            .back()
            .map_or(due_ns, |(last, _)| due_ns.max(*last));
        self.queue.push_back((due_ns, report));
    }

    /// The due time of the next queued report.
    pub fn next_due_ns(&self) -> Option<u64> {
        self.queue.front().map(|(due, _)| *due)
    }

    /// Drops the host connection (and what was queued for it), as an unplugged cable does.
    pub fn disconnect(&mut self) {
        self.conn = None;
        self.queue.clear();
    }

    /// Waits for socket activity or until `deadline_ns` (CLOCK_MONOTONIC), whichever comes first.
    pub fn wait_until(&self, deadline_ns: u64) {
        let mut fds = [
            libc::pollfd {
                fd: self.listener.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            },
            libc::pollfd {
                fd: -1,
                events: libc::POLLIN,
                revents: 0,
            },
        ];
        if let Some(c) = &self.conn {
            fds[1].fd = c.stream.as_raw_fd();
            if !c.tx.is_empty() {
                fds[1].events |= libc::POLLOUT;
            }
        }
        let now = crate::clock::monotonic_ns();
        if deadline_ns <= now {
            return;
        }
        let timeout = crate::clock::timespec_of_ns(deadline_ns - now);
        // SAFETY: `fds` and `timeout` are valid for the call; a null sigmask keeps the current one.
        unsafe {
            libc::ppoll(
                fds.as_mut_ptr(),
                fds.len() as libc::nfds_t,
                &timeout,
                std::ptr::null(),
            )
        };
    }

    /// Accepts a waiting host and reads what the host sent; returns its requests in order.
    pub fn service(&mut self, now_ns: u64) -> Vec<HostRequest> {
        self.accept(now_ns);
        self.read_requests()
    }

    /// Writes every queued report due by `now_ns`, and as much buffered output as the socket takes.
    pub fn flush_due(&mut self, now_ns: u64) {
        while let Some((due, report)) = self.queue.front().copied() {
            if due > now_ns {
                break;
            }
            self.queue.pop_front();
            self.push_frame(Channel::Input, &report);
        }
        self.flush();
    }

    /// Sends a feature report (the answer to GET_FEATURE) ahead of any input report not yet due.
    pub fn send_feature(&mut self, report: &[u8; 64]) {
        self.push_frame(Channel::Feature, report);
        self.flush();
    }

    fn accept(&mut self, now_ns: u64) {
        loop {
            match self.listener.accept() {
                Ok((stream, _)) => {
                    if stream.set_nonblocking(true).is_err() {
                        continue;
                    }
                    let _ = stream.set_nodelay(true);
                    self.disconnect();
                    self.connections_accepted += 1;
                    self.conn = Some(Connection {
                        stream,
                        decoder: FrameDecoder::new(),
                        tx: Vec::new(),
                        connected_ns: now_ns,
                    });
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => return,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                // A connection that died between SYN and accept: nothing to do.
                Err(_) => return,
            }
        }
    }

    fn read_requests(&mut self) -> Vec<HostRequest> {
        let mut requests = Vec::new();
        let Some(conn) = self.conn.as_mut() else {
            return requests;
        };
        let mut buf = [0u8; 4096];
        let mut closed = false;
        loop {
            match conn.stream.read(&mut buf) {
                Ok(0) => {
                    closed = true;
                    break;
                }
                Ok(n) => conn.decoder.feed(&buf[..n], |frame| match frame.channel {
                    Channel::GetFeature => requests.push(HostRequest::GetFeature(frame.body()[0])),
                    Channel::SetFeature => {
                        let mut report = [0u8; 64];
                        report.copy_from_slice(frame.body());
                        requests.push(HostRequest::SetFeature(report));
                    }
                    // Pod-to-host channels coming from the host are not requests; ignore them.
                    Channel::Input | Channel::Feature => {}
                }),
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(_) => {
                    closed = true;
                    break;
                }
            }
        }
        if closed {
            self.disconnect();
        }
        requests
    }

    fn push_frame(&mut self, channel: Channel, body: &[u8; 64]) {
        let Some(conn) = self.conn.as_mut() else {
            return;
        };
        let mut frame = [0u8; MAX_FRAME_LEN];
        match encode_frame(channel, body, &mut frame) {
            Ok(n) => conn.tx.extend_from_slice(&frame[..n]),
            Err(e) => unreachable!("a 64-byte body always fits a frame: {e:?}"),
        }
    }

    fn flush(&mut self) {
        let Some(conn) = self.conn.as_mut() else {
            return;
        };
        let mut gone = false;
        while !conn.tx.is_empty() {
            match conn.stream.write(&conn.tx) {
                Ok(0) => {
                    gone = true;
                    break;
                }
                Ok(n) => {
                    conn.tx.drain(..n);
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(_) => {
                    gone = true;
                    break;
                }
            }
        }
        if gone {
            self.disconnect();
        }
    }
}
