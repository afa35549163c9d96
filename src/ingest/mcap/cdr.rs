//! ROS 2 messages in CDR (the `cdr` message encoding of MCAP): a reader of the OMG CDR (XCDR1)
//! wire format as ROS 2 middlewares write it, and the three messages talo reads:
//! `sensor_msgs/msg/CompressedImage`, `sensor_msgs/msg/CameraInfo` and `tf2_msgs/msg/TFMessage`.
//!
//! A payload starts with a 4-byte encapsulation header (`00 00` big-endian or `00 01`
//! little-endian, then two option bytes); every primitive is aligned to its own size, counted
//! from the end of that header; strings are a `u32` length (including a terminating NUL) and the
//! bytes; sequences are a `u32` count and the elements; fixed arrays have no count.

use super::messages::{CalibrationMessage, ImageMessage, TransformMessage};

/// A cursor over a CDR payload. Every read names the field it reads, for the error message.
pub(super) struct CdrReader<'a> {
    body: &'a [u8],
    position: usize,
    little_endian: bool,
}

type Decoded<T> = std::result::Result<T, String>;

impl<'a> CdrReader<'a> {
    /// Checks the encapsulation header.
    pub fn new(payload: &'a [u8]) -> Decoded<Self> {
        let little_endian = match payload {
            [0x00, 0x00, _, _, ..] => false,
            [0x00, 0x01, _, _, ..] => true,
            [a, b, _, _, ..] => {
                return Err(format!(
                    "CDR encapsulation {a:02x} {b:02x} (expected plain CDR, 00 00 or 00 01)"
                ));
            }
            _ => {
                return Err(format!(
                    "{} bytes (expected a 4-byte CDR encapsulation header)",
                    payload.len()
                ));
            }
        };
        Ok(Self {
            body: &payload[4..],
            position: 0,
            little_endian,
        })
    }

    fn take(&mut self, count: usize, field: &str) -> Decoded<&'a [u8]> {
        let end = self
            .position
            .checked_add(count)
            .filter(|&end| end <= self.body.len())
            .ok_or_else(|| {
                format!(
                    "field `{field}`: the message ends at byte {} (expected {count} more bytes)",
                    self.body.len() + 4
                )
            })?;
        let bytes = &self.body[self.position..end];
        self.position = end;
        Ok(bytes)
    }

    fn align(&mut self, size: usize, field: &str) -> Decoded<()> {
        let padding = (size - self.position % size) % size;
        self.take(padding, field).map(|_| ())
    }

    fn fixed<const N: usize>(&mut self, field: &str) -> Decoded<[u8; N]> {
        self.align(N, field)?;
        let mut bytes: [u8; N] = self
            .take(N, field)?
            .try_into()
            .map_err(|_| format!("field `{field}`: short read"))?;
        if !self.little_endian {
            bytes.reverse();
        }
        Ok(bytes)
    }

    /// Only the tests read single bytes (of other messages); talo's messages have none it needs.
    #[cfg(test)]
    pub fn u8(&mut self, field: &str) -> Decoded<u8> {
        Ok(self.take(1, field)?[0])
    }

    pub fn u32(&mut self, field: &str) -> Decoded<u32> {
        Ok(u32::from_le_bytes(self.fixed(field)?))
    }

    pub fn i32(&mut self, field: &str) -> Decoded<i32> {
        Ok(i32::from_le_bytes(self.fixed(field)?))
    }

    pub fn f64(&mut self, field: &str) -> Decoded<f64> {
        Ok(f64::from_le_bytes(self.fixed(field)?))
    }

    /// A sequence count, checked against the bytes left (`element_size` each at least).
    pub fn count(&mut self, element_size: usize, field: &str) -> Decoded<usize> {
        let count = self.u32(field)? as usize;
        let left = self.body.len() - self.position;
        if count.saturating_mul(element_size) > left {
            return Err(format!(
                "field `{field}`: {count} elements do not fit in the {left} bytes left"
            ));
        }
        Ok(count)
    }

    pub fn string(&mut self, field: &str) -> Decoded<String> {
        let length = self.count(1, field)?;
        let bytes = self.take(length, field)?;
        let text = bytes.strip_suffix(&[0]).unwrap_or(bytes);
        String::from_utf8(text.to_vec()).map_err(|_| format!("field `{field}`: not UTF-8 text"))
    }

    /// A `uint8[]` sequence, borrowed.
    pub fn byte_sequence(&mut self, field: &str) -> Decoded<&'a [u8]> {
        let length = self.count(1, field)?;
        self.take(length, field)
    }

    pub fn f64_sequence(&mut self, field: &str) -> Decoded<Vec<f64>> {
        let count = self.count(8, field)?;
        (0..count).map(|_| self.f64(field)).collect()
    }

    pub fn f64_array<const N: usize>(&mut self, field: &str) -> Decoded<[f64; N]> {
        let mut values = [0.0; N];
        for value in &mut values {
            *value = self.f64(field)?;
        }
        Ok(values)
    }
}

/// `std_msgs/Header`: `builtin_interfaces/Time stamp {int32 sec, uint32 nanosec}`, `frame_id`.
/// Returns the stamp in ns and the frame.
fn header(r: &mut CdrReader) -> Decoded<(i64, String)> {
    let sec = r.i32("header.stamp.sec")?;
    let nanosec = r.u32("header.stamp.nanosec")?;
    let frame_id = r.string("header.frame_id")?;
    Ok((sec as i64 * 1_000_000_000 + nanosec as i64, frame_id))
}

/// `sensor_msgs/msg/CompressedImage`: header, `string format`, `uint8[] data`.
pub(super) fn compressed_image(payload: &[u8]) -> Decoded<ImageMessage<'_>> {
    let mut r = CdrReader::new(payload)?;
    let (stamp_ns, frame_id) = header(&mut r)?;
    let format = r.string("format")?;
    let data = r.byte_sequence("data")?;
    Ok(ImageMessage {
        stamp_ns,
        frame_id,
        format,
        data: data.into(),
    })
}

/// `sensor_msgs/msg/CameraInfo`: header, `uint32 height`, `uint32 width`, `string
/// distortion_model`, `float64[] d`, `float64[9] k`, then r, p, binning and ROI (not needed).
pub(super) fn camera_info(payload: &[u8]) -> Decoded<CalibrationMessage> {
    let mut r = CdrReader::new(payload)?;
    let (_, frame_id) = header(&mut r)?;
    let height = r.u32("height")?;
    let width = r.u32("width")?;
    let distortion_model = r.string("distortion_model")?;
    let d = r.f64_sequence("d")?;
    let k = r.f64_array::<9>("k")?;
    Ok(CalibrationMessage {
        frame_id,
        width,
        height,
        distortion_model,
        d,
        k: k.to_vec(),
    })
}

/// `tf2_msgs/msg/TFMessage`: `geometry_msgs/TransformStamped[] transforms`, each a header (frame
/// = parent), `string child_frame_id`, translation `x y z` and rotation `x y z w`.
pub(super) fn tf_message(payload: &[u8]) -> Decoded<Vec<TransformMessage>> {
    let mut r = CdrReader::new(payload)?;
    // A TransformStamped is at least 8 (stamp) + 4 + 4 (strings) + 56 (doubles) bytes.
    let count = r.count(72, "transforms")?;
    (0..count)
        .map(|_| {
            let (stamp_ns, parent) = header(&mut r)?;
            let child = r.string("child_frame_id")?;
            let translation = r.f64_array::<3>("transform.translation")?;
            let rotation_xyzw = r.f64_array::<4>("transform.rotation")?;
            Ok(TransformMessage {
                stamp_ns,
                parent,
                child,
                translation,
                rotation_xyzw,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The real rosbag2 recording (`../shared/data/mcap/ros2_talker.mcap`): its
    /// `rcl_interfaces/msg/Log` messages mix a stamp, a `uint8`, strings and a `uint32`, so they
    /// check the alignment rules against what a ROS 2 middleware wrote.
    #[test]
    fn real_ros2_log_and_string_messages_decode() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/data/mcap/ros2_talker.mcap");
        let Ok(file) = std::fs::File::open(&path) else {
            eprintln!("skipped: {} is absent", path.display());
            return;
        };
        let mut logs = 0;
        let mut strings = Vec::new();
        for message in mcap::io::MessageReader::new(std::io::BufReader::new(file)) {
            let message = message.unwrap();
            let schema = message.channel.schema.as_ref().unwrap().name.clone();
            let mut r = CdrReader::new(&message.data).unwrap();
            match schema.as_str() {
                "std_msgs/msg/String" => strings.push(r.string("data").unwrap()),
                "rcl_interfaces/msg/Log" => {
                    let sec = r.i32("stamp.sec").unwrap();
                    let _nanosec = r.u32("stamp.nanosec").unwrap();
                    let level = r.u8("level").unwrap();
                    let name = r.string("name").unwrap();
                    let msg = r.string("msg").unwrap();
                    let _file = r.string("file").unwrap();
                    let _function = r.string("function").unwrap();
                    let line = r.u32("line").unwrap();
                    assert!(sec > 1_500_000_000, "{sec}");
                    assert_eq!(level, 20, "INFO");
                    assert_eq!(name, "minimal_publisher");
                    assert!(msg.starts_with("Publishing: 'Hello, world! "), "{msg}");
                    assert!(line > 0);
                    logs += 1;
                }
                other => panic!("unexpected schema {other}"),
            }
        }
        assert_eq!(logs, 10);
        assert_eq!(strings.len(), 10);
        assert_eq!(strings[0], "Hello, world! 0");
    }

    #[test]
    fn big_endian_and_alignment_after_a_byte() {
        // 00 00 = big-endian; a u8, an f64 aligned to 8 (7 bytes of padding), then a u32.
        let mut payload = vec![0, 0, 0, 0, 7, 0, 0, 0, 0, 0, 0, 0];
        payload.extend(1.5f64.to_be_bytes());
        payload.extend(42u32.to_be_bytes());
        let mut r = CdrReader::new(&payload).unwrap();
        assert_eq!(r.u8("a").unwrap(), 7);
        assert_eq!(r.f64("b").unwrap(), 1.5);
        assert_eq!(r.u32("c").unwrap(), 42);
        assert!(r.u8("d").unwrap_err().contains("field `d`"));
    }

    #[test]
    fn xcdr2_and_oversized_sequences_are_refused() {
        assert!(CdrReader::new(&[0, 7, 0, 0]).is_err());
        let payload = [0, 1, 0, 0, 0xff, 0xff, 0xff, 0x7f];
        let mut r = CdrReader::new(&payload).unwrap();
        assert!(r.byte_sequence("data").unwrap_err().contains("do not fit"));
    }
}
