//! Serial framing (PROTOCOL.md, "Serial framing"): each frame is `channel (u8) ++ body`, COBS-encoded and
//! terminated by one 0x00. The decoder is streaming, allocation-free, resynchronises at the next 0x00
//! after any damage and counts the frames it had to drop.

/// Longest body a frame carries: one 64-byte report.
pub const MAX_BODY_LEN: usize = 64;
/// Longest decoded frame: channel byte + body.
pub const MAX_DECODED_LEN: usize = MAX_BODY_LEN + 1;
/// Longest encoded frame including the trailing 0x00 (COBS adds one byte per 254, plus the delimiter).
pub const MAX_FRAME_LEN: usize = MAX_DECODED_LEN + MAX_DECODED_LEN / 254 + 2;

/// What a frame carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Channel {
    /// Pod -> host: a 64-byte input report (SAMPLE).
    Input = 0x00,
    /// Host -> pod: 1 byte, the feature report id wanted.
    GetFeature = 0x01,
    /// Host -> pod: a 64-byte feature report (COMMAND).
    SetFeature = 0x02,
    /// Pod -> host: a 64-byte feature report answering GET_FEATURE.
    Feature = 0x03,
}

impl Channel {
    /// The channel for a wire byte, `None` if undefined.
    pub fn from_u8(value: u8) -> Option<Self> {
        match value {
            0x00 => Some(Channel::Input),
            0x01 => Some(Channel::GetFeature),
            0x02 => Some(Channel::SetFeature),
            0x03 => Some(Channel::Feature),
            _ => None,
        }
    }
    /// The body length this channel requires.
    pub fn body_len(self) -> usize {
        match self {
            Channel::GetFeature => 1,
            _ => MAX_BODY_LEN,
        }
    }
}

/// Why a frame could not be encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EncodeError {
    /// The body length is not the one the channel requires.
    WrongBodyLength {
        /// Length given.
        len: usize,
        /// Length the channel requires.
        expected: usize,
    },
    /// The output buffer is shorter than the encoded frame.
    BufferTooSmall {
        /// Bytes needed.
        needed: usize,
    },
}

/// COBS-encodes `channel ++ body` into `out` followed by 0x00; returns the bytes written.
pub fn encode_frame(channel: Channel, body: &[u8], out: &mut [u8]) -> Result<usize, EncodeError> {
    if body.len() != channel.body_len() {
        return Err(EncodeError::WrongBodyLength {
            len: body.len(),
            expected: channel.body_len(),
        });
    }
    let decoded_len = body.len() + 1;
    let needed = decoded_len + decoded_len / 254 + 2;
    if out.len() < needed {
        return Err(EncodeError::BufferTooSmall { needed });
    }
    let byte_at = |i: usize| if i == 0 { channel as u8 } else { body[i - 1] };
    // Standard COBS: each block starts with a code byte = distance to the next zero (or 0xFF for a full
    // block of 254 non-zero bytes).
    let mut code_pos = 0;
    let mut w = 1;
    let mut code: u8 = 1;
    for i in 0..decoded_len {
        let b = byte_at(i);
        if b == 0 {
            out[code_pos] = code;
            code_pos = w;
            w += 1;
            code = 1;
        } else {
            out[w] = b;
            w += 1;
            code += 1;
            if code == 0xFF {
                out[code_pos] = code;
                code_pos = w;
                w += 1;
                code = 1;
            }
        }
    }
    out[code_pos] = code;
    out[w] = 0;
    Ok(w + 1)
}

/// One decoded frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    /// The channel byte.
    pub channel: Channel,
    len: usize,
    body: [u8; MAX_BODY_LEN],
}

impl Frame {
    /// The frame body (64 bytes, or 1 for GET_FEATURE).
    pub fn body(&self) -> &[u8] {
        &self.body[..self.len]
    }
}

/// Streaming frame decoder: feed bytes, get whole valid frames; damaged frames are dropped and counted.
#[derive(Debug, Clone)]
pub struct FrameDecoder {
    buf: [u8; MAX_FRAME_LEN],
    len: usize,
    overflowed: bool,
    /// Frames dropped because their COBS encoding, length or channel was wrong.
    pub bad_frame_count: u32,
}

impl Default for FrameDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl FrameDecoder {
    /// An empty decoder.
    pub const fn new() -> Self {
        FrameDecoder {
            buf: [0; MAX_FRAME_LEN],
            len: 0,
            overflowed: false,
            bad_frame_count: 0,
        }
    }

    /// Feeds one byte; returns a frame when this byte completed a valid one.
    pub fn push(&mut self, byte: u8) -> Option<Frame> {
        if byte != 0 {
            if self.len < self.buf.len() {
                self.buf[self.len] = byte;
                self.len += 1;
            } else {
                self.overflowed = true;
            }
            return None;
        }
        let len = core::mem::replace(&mut self.len, 0);
        let overflowed = core::mem::replace(&mut self.overflowed, false);
        // An empty frame (0x00 right after 0x00) is not counted: senders may lead with a 0x00 to
        // resynchronise a receiver that joined mid-frame.
        if len == 0 && !overflowed {
            return None;
        }
        let frame = if overflowed {
            None
        } else {
            decode_cobs(&self.buf[..len])
        };
        if frame.is_none() {
            self.bad_frame_count = self.bad_frame_count.wrapping_add(1);
        }
        frame
    }

    /// Feeds many bytes, calling `on_frame` for every valid frame completed.
    pub fn feed(&mut self, data: &[u8], mut on_frame: impl FnMut(Frame)) {
        for &b in data {
            if let Some(f) = self.push(b) {
                on_frame(f);
            }
        }
    }
}

/// Decodes one COBS block sequence (without the delimiter) into a frame, `None` if invalid.
fn decode_cobs(enc: &[u8]) -> Option<Frame> {
    let mut out = [0u8; MAX_DECODED_LEN];
    let mut n = 0;
    let mut i = 0;
    while i < enc.len() {
        let code = enc[i] as usize;
        if code == 0 || i + code > enc.len() {
            return None;
        }
        for &b in &enc[i + 1..i + code] {
            if n >= out.len() {
                return None;
            }
            out[n] = b;
            n += 1;
        }
        i += code;
        // A zero follows every block except a full (0xFF) one and the last one.
        if code != 0xFF && i < enc.len() {
            if n >= out.len() {
                return None;
            }
            out[n] = 0;
            n += 1;
        }
    }
    if n == 0 {
        return None;
    }
    let channel = Channel::from_u8(out[0])?;
    let body_len = n - 1;
    if body_len != channel.body_len() {
        return None;
    }
    let mut body = [0u8; MAX_BODY_LEN];
    body[..body_len].copy_from_slice(&out[1..n]);
    Some(Frame {
        channel,
        len: body_len,
        body,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::vec::Vec;

    fn encode(channel: Channel, body: &[u8]) -> Vec<u8> {
        let mut out = [0u8; MAX_FRAME_LEN];
        let n = encode_frame(channel, body, &mut out).unwrap();
        out[..n].to_vec()
    }

    fn decode_all(dec: &mut FrameDecoder, data: &[u8]) -> Vec<Frame> {
        let mut frames = Vec::new();
        dec.feed(data, |f| frames.push(f));
        frames
    }

    #[test]
    fn round_trip_various_bodies() {
        let bodies: [[u8; 64]; 4] = [
            [0u8; 64],
            [0xFFu8; 64],
            core::array::from_fn(|i| i as u8),
            core::array::from_fn(|i| if i % 3 == 0 { 0 } else { 0x5A }),
        ];
        let mut dec = FrameDecoder::new();
        for body in &bodies {
            for ch in [Channel::Input, Channel::SetFeature, Channel::Feature] {
                let enc = encode(ch, body);
                assert_eq!(*enc.last().unwrap(), 0);
                assert!(!enc[..enc.len() - 1].contains(&0));
                assert!(enc.len() <= MAX_FRAME_LEN);
                let frames = decode_all(&mut dec, &enc);
                assert_eq!(frames.len(), 1);
                assert_eq!(frames[0].channel, ch);
                assert_eq!(frames[0].body(), &body[..]);
            }
        }
        let enc = encode(Channel::GetFeature, &[0x02]);
        assert_eq!(enc, [0x03, 0x01, 0x02, 0x00]);
        assert_eq!(dec.bad_frame_count, 0);
    }

    #[test]
    fn encoder_checks_lengths() {
        let mut out = [0u8; MAX_FRAME_LEN];
        assert_eq!(
            encode_frame(Channel::Input, &[1, 2], &mut out),
            Err(EncodeError::WrongBodyLength {
                len: 2,
                expected: 64
            })
        );
        let mut small = [0u8; 10];
        assert!(matches!(
            encode_frame(Channel::Input, &[1; 64], &mut small),
            Err(EncodeError::BufferTooSmall { .. })
        ));
    }

    #[test]
    fn resynchronises_after_damage_and_counts() {
        let good = encode(Channel::Input, &[7u8; 64]);
        let mut stream = Vec::new();
        stream.extend_from_slice(&good[10..]); // joined mid-frame
        stream.extend_from_slice(&good);
        let mut corrupt = good.clone();
        corrupt[0] = 0x03; // code byte pointing at the wrong place: length becomes wrong
        stream.extend_from_slice(&corrupt);
        stream.extend_from_slice(&[0x05, 0x01]); // truncated frame
        stream.push(0);
        stream.extend_from_slice(&[0xAA; 200]); // garbage longer than any frame
        stream.push(0);
        stream.extend_from_slice(&encode(Channel::Input, &[9u8; 64])[..]);
        // A well-formed COBS frame whose channel byte (7) is undefined.
        let mut bad_channel = std::vec![0x42u8, 7];
        bad_channel.extend_from_slice(&[1u8; 64]);
        bad_channel.push(0);
        stream.extend_from_slice(&bad_channel);
        stream.extend_from_slice(&[0, 0, 0]); // empty frames are ignored
        let mut dec = FrameDecoder::new();
        let frames = decode_all(&mut dec, &stream);
        assert_eq!(frames.len(), 2);
        assert_eq!(frames[0].body(), &[7u8; 64]);
        assert_eq!(frames[1].body(), &[9u8; 64]);
        assert_eq!(dec.bad_frame_count, 5);
    }

    #[test]
    fn byte_at_a_time_equals_bulk() {
        let enc = encode(
            Channel::Feature,
            &core::array::from_fn::<u8, 64, _>(|i| (i * 37) as u8),
        );
        let mut dec = FrameDecoder::new();
        let mut got = None;
        for &b in &enc {
            if let Some(f) = dec.push(b) {
                got = Some(f);
            }
        }
        assert_eq!(got.unwrap().channel, Channel::Feature);
    }
}
