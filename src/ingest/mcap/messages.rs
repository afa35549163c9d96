//! Which MCAP channels talo reads, chosen by schema name and message encoding, and the decoded
//! messages in one form whatever their encoding: compressed images, camera calibrations and
//! frame transforms. Every other channel is skipped.

use std::borrow::Cow;

use super::{cdr, foxglove};

/// What a channel carries, for talo.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Kind {
    Image,
    Calibration,
    Transforms,
}

impl Kind {
    pub fn name(self) -> &'static str {
        match self {
            Kind::Image => "image",
            Kind::Calibration => "calibration",
            Kind::Transforms => "transforms",
        }
    }
}

/// The schema family a channel's messages are decoded with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Codec {
    /// Foxglove schemas in protobuf (`foxglove.*`).
    FoxgloveProtobuf,
    /// ROS 2 messages in CDR.
    Ros2Cdr,
}

/// Every (schema name, message encoding) talo reads.
const KNOWN: [(&str, &str, Kind, Codec); 7] = [
    (
        "foxglove.CompressedImage",
        "protobuf",
        Kind::Image,
        Codec::FoxgloveProtobuf,
    ),
    (
        "sensor_msgs/msg/CompressedImage",
        "cdr",
        Kind::Image,
        Codec::Ros2Cdr,
    ),
    (
        "foxglove.CameraCalibration",
        "protobuf",
        Kind::Calibration,
        Codec::FoxgloveProtobuf,
    ),
    (
        "sensor_msgs/msg/CameraInfo",
        "cdr",
        Kind::Calibration,
        Codec::Ros2Cdr,
    ),
    (
        "foxglove.FrameTransform",
        "protobuf",
        Kind::Transforms,
        Codec::FoxgloveProtobuf,
    ),
    (
        "foxglove.FrameTransforms",
        "protobuf",
        Kind::Transforms,
        Codec::FoxgloveProtobuf,
    ),
    (
        "tf2_msgs/msg/TFMessage",
        "cdr",
        Kind::Transforms,
        Codec::Ros2Cdr,
    ),
];

/// What talo reads from a channel with this schema and message encoding, if anything.
pub(super) fn classify(schema_name: Option<&str>, message_encoding: &str) -> Option<(Kind, Codec)> {
    let schema_name = schema_name?;
    KNOWN
        .iter()
        .find(|(name, encoding, _, _)| *name == schema_name && *encoding == message_encoding)
        .map(|&(_, _, kind, codec)| (kind, codec))
}

/// The image schemas talo reads, for error messages.
pub(super) fn image_schemas() -> String {
    KNOWN
        .iter()
        .filter(|(_, _, kind, _)| *kind == Kind::Image)
        .map(|(name, encoding, _, _)| format!("{name} ({encoding})"))
        .collect::<Vec<_>>()
        .join(" or ")
}

/// A compressed image: JPEG or PNG bytes and where and when they were taken.
pub(super) struct ImageMessage<'a> {
    /// Capture time, ns; 0 when the message has none.
    pub stamp_ns: i64,
    /// The camera's frame (OpenCV axes by the Foxglove and ROS conventions).
    pub frame_id: String,
    /// The format the message declares (`jpeg`, `png`, `bgr8; jpeg compressed bgr8`, …).
    pub format: String,
    pub data: Cow<'a, [u8]>,
}

/// A pinhole calibration: ROS `CameraInfo` or Foxglove `CameraCalibration`.
pub(super) struct CalibrationMessage {
    pub frame_id: String,
    pub width: u32,
    pub height: u32,
    /// `plumb_bob`, `rational_polynomial`, … (empty when none is given).
    pub distortion_model: String,
    pub d: Vec<f64>,
    /// The 3×3 row-major camera matrix of the raw image.
    pub k: Vec<f64>,
}

/// One transform of a TF tree: the pose of `child` in `parent`, `p_parent = R·p_child + t`.
pub(super) struct TransformMessage {
    pub stamp_ns: i64,
    pub parent: String,
    pub child: String,
    pub translation: [f64; 3],
    pub rotation_xyzw: [f64; 4],
}

pub(super) fn image(codec: Codec, payload: &[u8]) -> Result<ImageMessage<'_>, String> {
    match codec {
        Codec::FoxgloveProtobuf => foxglove::compressed_image(payload),
        Codec::Ros2Cdr => cdr::compressed_image(payload),
    }
}

/// An image message without its pixels (cheaper: the data is skipped where the encoding allows).
pub(super) fn image_header(codec: Codec, payload: &[u8]) -> Result<ImageMessage<'_>, String> {
    match codec {
        Codec::FoxgloveProtobuf => foxglove::compressed_image_header(payload),
        Codec::Ros2Cdr => cdr::compressed_image(payload),
    }
}

pub(super) fn calibration(codec: Codec, payload: &[u8]) -> Result<CalibrationMessage, String> {
    match codec {
        Codec::FoxgloveProtobuf => foxglove::camera_calibration(payload),
        Codec::Ros2Cdr => cdr::camera_info(payload),
    }
}

pub(super) fn transforms(
    codec: Codec,
    schema_name: &str,
    payload: &[u8],
) -> Result<Vec<TransformMessage>, String> {
    match codec {
        Codec::FoxgloveProtobuf if schema_name == "foxglove.FrameTransform" => {
            foxglove::frame_transform(payload).map(|t| vec![t])
        }
        Codec::FoxgloveProtobuf => foxglove::frame_transforms(payload),
        Codec::Ros2Cdr => cdr::tf_message(payload),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn channels_are_chosen_by_schema_and_encoding() {
        assert_eq!(
            classify(Some("foxglove.CompressedImage"), "protobuf"),
            Some((Kind::Image, Codec::FoxgloveProtobuf))
        );
        assert_eq!(
            classify(Some("tf2_msgs/msg/TFMessage"), "cdr"),
            Some((Kind::Transforms, Codec::Ros2Cdr))
        );
        // The same schema in another encoding (ROS 1, JSON) is not read.
        assert_eq!(classify(Some("tf2_msgs/TFMessage"), "ros1"), None);
        assert_eq!(classify(Some("foxglove.CompressedImage"), "json"), None);
        assert_eq!(classify(None, "json"), None);
    }
}
