//! Foxglove schemas in protobuf (the `protobuf` message encoding, schema names `foxglove.*`):
//! the fields talo reads of `CompressedImage`, `CameraCalibration`, `FrameTransform` and
//! `FrameTransforms`, with the field numbers of the published `.proto` files. Fields talo does
//! not declare are skipped by the decoder, so newer schema versions still decode.

use prost::Message;

use super::messages::{CalibrationMessage, ImageMessage, TransformMessage};

/// `google.protobuf.Timestamp`.
#[derive(Clone, PartialEq, prost::Message)]
struct Timestamp {
    #[prost(int64, tag = "1")]
    seconds: i64,
    #[prost(int32, tag = "2")]
    nanos: i32,
}

/// Nanoseconds of a `google.protobuf.Timestamp` (0 when absent); refused when the seconds do not
/// fit in i64 nanoseconds (about ±292 years) or the nanoseconds are outside 0…999 999 999.
fn timestamp_ns(timestamp: &Option<Timestamp>) -> Result<i64, String> {
    let Some(t) = timestamp else {
        return Ok(0);
    };
    if !(0..1_000_000_000).contains(&t.nanos) {
        return Err(format!(
            "timestamp.nanos {} (expected 0 to 999999999)",
            t.nanos
        ));
    }
    t.seconds
        .checked_mul(1_000_000_000)
        .and_then(|ns| ns.checked_add(i64::from(t.nanos)))
        .ok_or_else(|| {
            format!(
                "timestamp.seconds {} (expected a time within ±292 years of 1970)",
                t.seconds
            )
        })
}

/// `foxglove.CompressedImage`.
#[derive(Clone, PartialEq, prost::Message)]
struct CompressedImage {
    #[prost(message, optional, tag = "1")]
    timestamp: Option<Timestamp>,
    #[prost(bytes = "vec", tag = "2")]
    data: Vec<u8>,
    #[prost(string, tag = "3")]
    format: String,
    #[prost(string, tag = "4")]
    frame_id: String,
}

/// `foxglove.CompressedImage` without `data` (field 2), which the decoder then skips.
#[derive(Clone, PartialEq, prost::Message)]
struct CompressedImageHeader {
    #[prost(message, optional, tag = "1")]
    timestamp: Option<Timestamp>,
    #[prost(string, tag = "3")]
    format: String,
    #[prost(string, tag = "4")]
    frame_id: String,
}

/// `foxglove.CameraCalibration`.
#[derive(Clone, PartialEq, prost::Message)]
struct CameraCalibration {
    #[prost(message, optional, tag = "1")]
    timestamp: Option<Timestamp>,
    #[prost(fixed32, tag = "2")]
    width: u32,
    #[prost(fixed32, tag = "3")]
    height: u32,
    #[prost(string, tag = "4")]
    distortion_model: String,
    #[prost(double, repeated, tag = "5")]
    d: Vec<f64>,
    #[prost(double, repeated, tag = "6")]
    k: Vec<f64>,
    #[prost(string, tag = "9")]
    frame_id: String,
}

/// `foxglove.Vector3`.
#[derive(Clone, PartialEq, prost::Message)]
struct Vector3 {
    #[prost(double, tag = "1")]
    x: f64,
    #[prost(double, tag = "2")]
    y: f64,
    #[prost(double, tag = "3")]
    z: f64,
}

/// `foxglove.Quaternion`.
#[derive(Clone, PartialEq, prost::Message)]
struct Quaternion {
    #[prost(double, tag = "1")]
    x: f64,
    #[prost(double, tag = "2")]
    y: f64,
    #[prost(double, tag = "3")]
    z: f64,
    #[prost(double, tag = "4")]
    w: f64,
}

/// `foxglove.FrameTransform`: the pose of the child frame in the parent frame.
#[derive(Clone, PartialEq, prost::Message)]
struct FrameTransform {
    #[prost(message, optional, tag = "1")]
    timestamp: Option<Timestamp>,
    #[prost(string, tag = "2")]
    parent_frame_id: String,
    #[prost(string, tag = "3")]
    child_frame_id: String,
    #[prost(message, optional, tag = "4")]
    translation: Option<Vector3>,
    #[prost(message, optional, tag = "5")]
    rotation: Option<Quaternion>,
}

/// `foxglove.FrameTransforms`.
#[derive(Clone, PartialEq, prost::Message)]
struct FrameTransforms {
    #[prost(message, repeated, tag = "1")]
    transforms: Vec<FrameTransform>,
}

fn decode<M: Message + Default>(payload: &[u8]) -> Result<M, String> {
    M::decode(payload).map_err(|e| format!("not a valid protobuf message: {e}"))
}

pub(super) fn compressed_image(payload: &[u8]) -> Result<ImageMessage<'static>, String> {
    let m: CompressedImage = decode(payload)?;
    Ok(ImageMessage {
        stamp_ns: timestamp_ns(&m.timestamp)?,
        frame_id: m.frame_id,
        format: m.format,
        data: m.data.into(),
    })
}

pub(super) fn compressed_image_header(payload: &[u8]) -> Result<ImageMessage<'static>, String> {
    let m: CompressedImageHeader = decode(payload)?;
    Ok(ImageMessage {
        stamp_ns: timestamp_ns(&m.timestamp)?,
        frame_id: m.frame_id,
        format: m.format,
        data: Vec::new().into(),
    })
}

pub(super) fn camera_calibration(payload: &[u8]) -> Result<CalibrationMessage, String> {
    let m: CameraCalibration = decode(payload)?;
    Ok(CalibrationMessage {
        frame_id: m.frame_id,
        width: m.width,
        height: m.height,
        distortion_model: m.distortion_model,
        d: m.d,
        k: m.k,
    })
}

fn transform(m: FrameTransform) -> Result<TransformMessage, String> {
    let t = m.translation.unwrap_or_default();
    // An absent rotation is the identity (an all-zero quaternion is left for the caller to refuse).
    let q = m.rotation.unwrap_or(Quaternion {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    });
    Ok(TransformMessage {
        stamp_ns: timestamp_ns(&m.timestamp)?,
        parent: m.parent_frame_id,
        child: m.child_frame_id,
        translation: [t.x, t.y, t.z],
        rotation_xyzw: [q.x, q.y, q.z, q.w],
    })
}

pub(super) fn frame_transform(payload: &[u8]) -> Result<TransformMessage, String> {
    decode::<FrameTransform>(payload).and_then(transform)
}

pub(super) fn frame_transforms(payload: &[u8]) -> Result<Vec<TransformMessage>, String> {
    let m: FrameTransforms = decode(payload)?;
    m.transforms.into_iter().map(transform).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_header_skips_the_data_and_agrees_with_the_full_message() {
        let message = CompressedImage {
            timestamp: Some(Timestamp {
                seconds: 1_700_000_000,
                nanos: 5,
            }),
            data: vec![1, 2, 3],
            format: "png".into(),
            frame_id: "cam".into(),
        };
        let bytes = message.encode_to_vec();
        let full = compressed_image(&bytes).unwrap();
        let header = compressed_image_header(&bytes).unwrap();
        assert_eq!(full.stamp_ns, 1_700_000_000_000_000_005);
        assert_eq!(&*full.data, &[1, 2, 3]);
        assert_eq!(
            (header.stamp_ns, header.frame_id.as_str()),
            (full.stamp_ns, "cam")
        );
        assert!(header.data.is_empty());
        assert!(compressed_image(&[0xff, 0xff]).is_err());
    }

    /// Fuzz finding (`mcap_messages`): seconds near i64::MAX overflowed the nanoseconds.
    #[test]
    fn timestamps_beyond_i64_nanoseconds_or_with_bad_nanos_are_refused() {
        let transform = |seconds, nanos| FrameTransform {
            timestamp: Some(Timestamp { seconds, nanos }),
            ..FrameTransform::default()
        };
        let refused = |m: FrameTransform| frame_transform(&m.encode_to_vec()).err();
        assert!(
            refused(transform(i64::MAX / 2, 0)).is_some_and(|e| e.contains("timestamp.seconds"))
        );
        assert!(
            refused(transform(-9_300_000_000, 0)).is_some_and(|e| e.contains("timestamp.seconds"))
        );
        assert!(refused(transform(1, -1)).is_some_and(|e| e.contains("timestamp.nanos -1")));
        assert!(refused(transform(1, 1_000_000_000)).is_some());
        let ok = frame_transform(&transform(-1, 999_999_999).encode_to_vec()).unwrap();
        assert_eq!(ok.stamp_ns, -1);
    }
}
