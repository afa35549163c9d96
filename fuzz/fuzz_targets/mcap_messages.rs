//! MCAP message payloads: the first byte chooses a (schema, encoding) talo reads, the rest is one
//! message, decoded as `talo ingest mcap` decodes it (CDR or Foxglove protobuf).
#![no_main]

use libfuzzer_sys::fuzz_target;

const CHANNELS: [(&str, &str); 7] = [
    ("foxglove.CompressedImage", "protobuf"),
    ("sensor_msgs/msg/CompressedImage", "cdr"),
    ("foxglove.CameraCalibration", "protobuf"),
    ("sensor_msgs/msg/CameraInfo", "cdr"),
    ("foxglove.FrameTransform", "protobuf"),
    ("foxglove.FrameTransforms", "protobuf"),
    ("tf2_msgs/msg/TFMessage", "cdr"),
];

fuzz_target!(|data: &[u8]| {
    let Some((&which, payload)) = data.split_first() else {
        return;
    };
    let (schema, encoding) = CHANNELS[which as usize % CHANNELS.len()];
    let decoded = talo::ingest::mcap::decode_message(schema, encoding, payload);
    assert!(
        decoded.is_some(),
        "{schema} ({encoding}) is a channel talo reads"
    );
});
