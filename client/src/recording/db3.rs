//! librealsense ROS2 `.db3` recordings (SQLite, CDR-encoded messages).
//!
//! Depth frames are `sensor_msgs/msg/CompressedImage` on
//! `/device_0/sensor_N/Depth_0/image/data/compressedDepth` (format `16UC1; compressedDepth
//! png`: a 12-byte header, then a 16-bit grayscale PNG), or plain `sensor_msgs/msg/Image` on
//! `…/Depth_0/image/data`. Intrinsics are a `std_msgs/String` of `key=value;` pairs on
//! `…/Depth_0/camera_info` (with the rs2 model name and nine-digit floats, exact for f32), the
//! depth scale a `std_msgs/String` on `…/option/Depth_Units/value`.

use std::path::Path;

use rusqlite::{Connection, OpenFlags};
use stiction_shared::{DistortionModel, FrameHeader, Intrinsics};

use super::ros::{Reader, key_values, mono16_image, sensor_topic};
use super::{FrameSink, RecordedFrame, RecordingError};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Topic {
    CompressedDepth,
    RawDepth,
    CameraInfo,
    DepthUnits,
}

fn classify(topic: &str) -> Option<Topic> {
    match sensor_topic(topic)? {
        "Depth_0/image/data/compressedDepth" => Some(Topic::CompressedDepth),
        "Depth_0/image/data" => Some(Topic::RawDepth),
        "Depth_0/camera_info" => Some(Topic::CameraInfo),
        "option/Depth_Units/value" => Some(Topic::DepthUnits),
        _ => None,
    }
}

fn connect(path: &Path) -> Result<Connection, RecordingError> {
    let conn = Connection::open_with_flags(path, OpenFlags::SQLITE_OPEN_READ_ONLY)
        .map_err(|e| RecordingError::file(path, format!("cannot open as SQLite: {e}")))?;
    Ok(conn)
}

/// Checks that the file is a ROS2 bag with a depth stream.
pub(crate) fn check(path: &Path) -> Result<(), RecordingError> {
    let conn = connect(path)?;
    let mut stmt = conn.prepare("SELECT name FROM topics").map_err(|e| {
        RecordingError::file(path, format!("not a ROS2 bag (no topics table): {e}"))
    })?;
    let names = stmt
        .query_map([], |row| row.get::<_, String>(0))
        .and_then(|rows| rows.collect::<Result<Vec<_>, _>>())
        .map_err(|e| RecordingError::file(path, format!("cannot read the topics: {e}")))?;
    let has_depth = names
        .iter()
        .any(|n| matches!(classify(n), Some(Topic::CompressedDepth | Topic::RawDepth)));
    if has_depth {
        Ok(())
    } else {
        Err(RecordingError::file(
            path,
            "the bag has no depth stream (/device_0/sensor_N/Depth_0/image/data)",
        ))
    }
}

/// Intrinsics from librealsense's camera_info string.
fn camera_info(text: &str) -> Result<(u32, u32, Intrinsics), String> {
    let mut width = None;
    let mut height = None;
    let mut i = Intrinsics::pinhole(0.0, 0.0, 0.0, 0.0);
    let num = |k: &str, v: &str| {
        v.parse::<f32>()
            .map_err(|_| format!("camera_info {k}='{v}' is not a number"))
    };
    for (k, v) in key_values(text) {
        match k {
            "width" => width = v.parse().ok(),
            "height" => height = v.parse().ok(),
            "fx" => i.fx = num(k, v)?,
            "fy" => i.fy = num(k, v)?,
            "ppx" => i.ppx = num(k, v)?,
            "ppy" => i.ppy = num(k, v)?,
            "model" => {
                i.model = DistortionModel::from_rs2_name(v)
                    .ok_or_else(|| format!("unknown distortion model '{v}'"))?
                    as u32
            }
            "coeffs" => {
                for (c, s) in i.coeffs.iter_mut().zip(v.split(',')) {
                    *c = num(k, s)?;
                }
            }
            _ => {}
        }
    }
    match (width, height) {
        (Some(w), Some(h)) => Ok((w, h, i)),
        _ => Err(format!("camera_info lacks width or height: '{text}'")),
    }
}

/// Decodes a `compressedDepth` payload of a CompressedImage message.
fn compressed_depth(data: &[u8]) -> Result<(u64, u32, u32, Vec<u16>), String> {
    let mut r = Reader::cdr(data)?;
    let stamp = r.header()?;
    let format = r.string()?.to_owned();
    let blob = r.blob()?;
    if !format.starts_with("16UC1") || !format.contains("png") {
        return Err(format!(
            "compressed depth format '{format}' is not '16UC1; compressedDepth png'"
        ));
    }
    // compressed_depth_image_transport's ConfigHeader: format (i32) and two float
    // quantisation parameters, unused for 16UC1.
    let png_bytes = blob
        .get(12..)
        .ok_or("compressed depth shorter than its 12-byte header")?;
    let decoder = png::Decoder::new(std::io::Cursor::new(png_bytes));
    let mut reader = decoder
        .read_info()
        .map_err(|e| format!("bad depth PNG: {e}"))?;
    let (color, bits) = reader.output_color_type();
    if color != png::ColorType::Grayscale || bits != png::BitDepth::Sixteen {
        return Err(format!(
            "depth PNG is {color:?} {bits:?}, not 16-bit grayscale"
        ));
    }
    let size = reader
        .output_buffer_size()
        .ok_or("depth PNG is too large")?;
    let mut buf = vec![0u8; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| format!("bad depth PNG: {e}"))?;
    // PNG stores 16-bit samples big-endian.
    let depth = buf[..info.buffer_size()]
        .chunks_exact(2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]))
        .collect();
    Ok((stamp, info.width, info.height, depth))
}

/// Streams the depth frames of a ROS2 bag to `sink`.
pub(crate) fn read(path: &Path, sink: &FrameSink) {
    if let Err(e) = stream(path, sink) {
        sink.send(Err(e));
    }
}

fn stream(path: &Path, sink: &FrameSink) -> Result<(), RecordingError> {
    let conn = connect(path)?;
    let sql_error = |index: usize, e: rusqlite::Error| {
        RecordingError::frame(path, index, format!("the database is damaged: {e}"))
    };
    let mut stmt = conn
        .prepare(
            "SELECT t.name, m.data FROM messages m JOIN topics t ON m.topic_id = t.id \
             ORDER BY m.timestamp, m.id",
        )
        .map_err(|e| sql_error(0, e))?;
    let mut rows = stmt.query([]).map_err(|e| sql_error(0, e))?;
    let mut info: Option<(u32, u32, Intrinsics)> = None;
    let mut depth_scale: Option<f32> = None;
    let mut index = 0usize;
    let fail = |index: usize, reason: String| RecordingError::frame(path, index, reason);
    loop {
        let row = match rows.next() {
            Ok(Some(row)) => row,
            Ok(None) => break,
            Err(e) => return Err(sql_error(index, e)),
        };
        let topic: String = row.get(0).map_err(|e| sql_error(index, e))?;
        let Some(kind) = classify(&topic) else {
            continue;
        };
        let data: Vec<u8> = row.get(1).map_err(|e| sql_error(index, e))?;
        match kind {
            Topic::CameraInfo => {
                let text = Reader::cdr(&data)
                    .and_then(|mut r| r.string().map(str::to_owned))
                    .map_err(|e| fail(index, format!("bad camera_info: {e}")))?;
                info = Some(camera_info(&text).map_err(|e| fail(index, e))?);
            }
            Topic::DepthUnits => {
                let text = Reader::cdr(&data)
                    .and_then(|mut r| r.string().map(str::to_owned))
                    .map_err(|e| fail(index, format!("bad Depth_Units: {e}")))?;
                let scale = text
                    .trim()
                    .parse::<f32>()
                    .map_err(|_| fail(index, format!("Depth_Units '{text}' is not a number")))?;
                depth_scale = Some(scale);
            }
            Topic::CompressedDepth | Topic::RawDepth => {
                let decoded = if kind == Topic::CompressedDepth {
                    compressed_depth(&data)
                } else {
                    Reader::cdr(&data).and_then(mono16_image)
                };
                let (stamp, width, height, depth) =
                    decoded.map_err(|e| fail(index, format!("bad depth image: {e}")))?;
                let (iw, ih, intrinsics) =
                    info.ok_or_else(|| fail(index, "depth image before any camera_info".into()))?;
                if (iw, ih) != (width, height) {
                    return Err(fail(
                        index,
                        format!("image is {width}x{height} but camera_info says {iw}x{ih}"),
                    ));
                }
                let scale = depth_scale.ok_or_else(|| {
                    fail(index, "depth image before the Depth_Units option".into())
                })?;
                let mut header =
                    FrameHeader::new(index as u64, width, height, scale, intrinsics, None);
                header.capture_time_ns = stamp;
                if !sink.send(Ok(RecordedFrame { header, depth })) {
                    return Ok(());
                }
                index += 1;
            }
        }
    }
    if index == 0 {
        return Err(fail(0, "the bag holds no depth frames".into()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_info_strings_parse_exactly() {
        let (w, h, i) = camera_info(
            "width=64;height=48;fx=50.5;ppx=31.75;fy=51.25;ppy=23.5;model=Brown Conrady;\
             coeffs=0.100000001,-0.0500000007,0.00100000005,0.00200000009,0.00999999978",
        )
        .unwrap();
        assert_eq!((w, h), (64, 48));
        assert_eq!(i.fx, 50.5);
        assert_eq!(i.model, DistortionModel::BrownConrady as u32);
        assert_eq!(i.coeffs, [0.1, -0.05, 0.001, 0.002, 0.01]);
        assert!(camera_info("fx=1").is_err());
        assert!(camera_info("width=1;height=1;model=Nonsense").is_err());
    }
}
