//! librealsense ROS1 `.bag` recordings.
//!
//! Depth frames are `sensor_msgs/Image` (mono16/16UC1) on
//! `/device_0/sensor_N/Depth_0/image/data`; the intrinsics a `sensor_msgs/CameraInfo` on
//! `…/Depth_0/info/camera_info` (K, D, and the rs2 distortion name as `distortion_model`);
//! the depth scale a `std_msgs/Float32` on `/device_0/sensor_N/option/Depth_Units/value`.

use std::collections::HashMap;
use std::path::Path;

use rosbag::{ChunkRecord, MessageRecord, RosBag};
use stiction_shared::{DistortionModel, FrameHeader, Intrinsics};

use super::ros::{Reader, mono16_image, sensor_topic};
use super::{FrameSink, RecordedFrame, RecordingError};

/// What a connection carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Topic {
    Depth,
    CameraInfo,
    DepthUnits,
}

fn classify(topic: &str) -> Option<Topic> {
    match sensor_topic(topic)? {
        "Depth_0/image/data" => Some(Topic::Depth),
        "Depth_0/info/camera_info" => Some(Topic::CameraInfo),
        "option/Depth_Units/value" => Some(Topic::DepthUnits),
        _ => None,
    }
}

/// Where a bag's header says things are.
#[derive(Debug, Clone, Copy)]
struct Layout {
    /// Where the index section starts (0: the recorder never closed the bag).
    index_pos: u64,
    /// Byte offset of the 8-byte `index_pos` value in the file.
    index_pos_at: usize,
    /// Where the first record after the bag header starts.
    records_at: usize,
}

fn layout(data: &[u8]) -> Option<Layout> {
    const VERSION: &[u8] = b"#ROSBAG V2.0\n";
    let rest = data.strip_prefix(VERSION)?;
    let u32_at = |b: &[u8], at: usize| -> Option<usize> {
        Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?) as usize)
    };
    let header_len = u32_at(rest, 0)?;
    let data_len = u32_at(rest, 4 + header_len)?;
    let records_at = VERSION.len() + 4 + header_len + 4 + data_len;
    let mut at = 4;
    while at + 4 <= 4 + header_len {
        let len = u32_at(rest, at)?;
        let field = rest.get(at + 4..at + 4 + len)?;
        if let Some(value) = field.strip_prefix(b"index_pos=") {
            return Some(Layout {
                index_pos: u64::from_le_bytes(value.try_into().ok()?),
                index_pos_at: VERSION.len() + at + 4 + "index_pos=".len(),
                records_at,
            });
        }
        at += 4 + len;
    }
    None
}

/// The end of the last record that lies wholly inside `data`.
fn complete_records_end(data: &[u8], mut at: usize) -> usize {
    let u32_at = |at: usize| -> Option<usize> {
        Some(u32::from_le_bytes(data.get(at..at + 4)?.try_into().ok()?) as usize)
    };
    loop {
        let Some(header_len) = u32_at(at) else {
            return at;
        };
        let Some(data_len) = u32_at(at + 4 + header_len) else {
            return at;
        };
        let end = at + 4 + header_len + 4 + data_len;
        if end > data.len() {
            return at;
        }
        at = end;
    }
}

/// Checks the bag header.
pub(crate) fn check(path: &Path) -> Result<(), RecordingError> {
    use std::io::Read;
    let mut head = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(1 << 16).read_to_end(&mut head))
        .map_err(|e| RecordingError::file(path, format!("cannot read: {e}")))?;
    layout(&head)
        .map(drop)
        .ok_or_else(|| RecordingError::file(path, "not a readable ROS1 bag (bad header)"))
}

/// Intrinsics from a ROS1 `sensor_msgs/CameraInfo` as librealsense writes it.
fn camera_info(data: &[u8]) -> Result<(u32, u32, Intrinsics), String> {
    let mut r = Reader::ros1(data);
    r.header()?;
    let height = r.u32()?;
    let width = r.u32()?;
    let model_name = r.string()?.to_owned();
    let d_len = r.u32()? as usize;
    let d = r.f64s(d_len)?;
    let k = r.f64s(9)?;
    let model = DistortionModel::from_rs2_name(&model_name)
        .ok_or_else(|| format!("unknown distortion model '{model_name}'"))?;
    let mut coeffs = [0f32; 5];
    for (c, v) in coeffs.iter_mut().zip(&d) {
        // librealsense stores its float coefficients widened to double: narrowing is exact.
        *c = *v as f32;
    }
    let intrinsics = Intrinsics {
        fx: k[0] as f32,
        fy: k[4] as f32,
        ppx: k[2] as f32,
        ppy: k[5] as f32,
        model: model as u32,
        coeffs,
    };
    Ok((width, height, intrinsics))
}

/// Streams the depth frames of a bag to `sink`.
///
/// The `rosbag` crate reads up to the index position the bag's header records, so a bag cut
/// short (the file ends before that position) or never closed (position 0, the recorder
/// died) is read through a copy that ends after its last complete record, with the position
/// set there: every complete frame is delivered, then an error (cut short) or a warning
/// (never closed) says where it ends.
pub(crate) fn read(path: &Path, sink: &FrameSink) {
    let fail = |reason: String| {
        sink.send(Err(RecordingError::file(path, reason)));
    };
    let len = match std::fs::metadata(path) {
        Ok(m) => m.len(),
        Err(e) => return fail(format!("cannot read: {e}")),
    };
    let mut head = Vec::new();
    if let Err(e) = std::fs::File::open(path).and_then(|f| {
        use std::io::Read;
        f.take(1 << 16).read_to_end(&mut head)
    }) {
        return fail(format!("cannot read: {e}"));
    }
    let Some(layout) = layout(&head) else {
        return fail("not a readable ROS1 bag (bad header)".into());
    };
    if layout.index_pos != 0 && layout.index_pos <= len {
        if stream(path, path, sink) == Some(0) {
            fail("the bag holds no depth frames (no /device_0/sensor_N/Depth_0/image/data)".into());
        }
        return;
    }
    // Cut short or never closed: read a repaired copy.
    let mut data = match std::fs::read(path) {
        Ok(d) => d,
        Err(e) => return fail(format!("cannot read: {e}")),
    };
    let end = complete_records_end(&data, layout.records_at);
    data.truncate(end);
    data[layout.index_pos_at..layout.index_pos_at + 8].copy_from_slice(&(end as u64).to_le_bytes());
    let repaired = match tempfile::NamedTempFile::new().and_then(|mut f| {
        use std::io::Write;
        f.write_all(&data)?;
        Ok(f)
    }) {
        Ok(f) => f,
        Err(e) => return fail(format!("cannot make a repaired copy to read: {e}")),
    };
    let Some(frames) = stream(repaired.path(), path, sink) else {
        return;
    };
    if layout.index_pos == 0 {
        sink.warn(format!(
            "{}: the bag was never closed (the recorder stopped before finishing it): read \
             {frames} complete frame(s) up to byte {end}",
            path.display()
        ));
    } else {
        sink.send(Err(RecordingError::frame(
            path,
            frames,
            format!(
                "the bag is cut short: it ends at byte {len}, inside this frame or before it; \
                 its index should start at byte {}",
                layout.index_pos
            ),
        )));
    }
}

/// Streams the frames of the bag at `bag` (errors name `shown`); returns the number of frames
/// sent, or `None` after an error or when the consumer went away.
fn stream(bag_path: &Path, shown: &Path, sink: &FrameSink) -> Option<usize> {
    let path = shown;
    let bag = match RosBag::new(bag_path) {
        Ok(bag) => bag,
        Err(e) => {
            sink.send(Err(RecordingError::file(
                path,
                format!("not a readable ROS1 bag: {e}"),
            )));
            return None;
        }
    };
    let mut topics: HashMap<u32, Topic> = HashMap::new();
    let mut info: Option<(u32, u32, Intrinsics)> = None;
    let mut depth_scale: Option<f32> = None;
    let mut index = 0usize;
    let fail = |index: usize, reason: String| {
        sink.send(Err(RecordingError::frame(path, index, reason)));
        None
    };
    for record in bag.chunk_records() {
        let chunk = match record {
            Ok(ChunkRecord::Chunk(chunk)) => chunk,
            Ok(ChunkRecord::IndexData(_)) => continue,
            Err(e) => return fail(index, format!("the bag is damaged here: {e}")),
        };
        for message in chunk.messages() {
            let data = match message {
                Ok(MessageRecord::Connection(c)) => {
                    if let Some(t) = classify(c.topic) {
                        topics.insert(c.id, t);
                    }
                    continue;
                }
                Ok(MessageRecord::MessageData(m)) => m,
                Err(e) => return fail(index, format!("the bag is damaged here: {e}")),
            };
            match topics.get(&data.conn_id) {
                Some(Topic::CameraInfo) => match camera_info(data.data) {
                    Ok(i) => info = Some(i),
                    Err(e) => return fail(index, format!("bad depth camera_info: {e}")),
                },
                Some(Topic::DepthUnits) => match Reader::ros1(data.data).f32() {
                    Ok(v) => depth_scale = Some(v),
                    Err(e) => return fail(index, format!("bad Depth_Units value: {e}")),
                },
                Some(Topic::Depth) => {
                    let (stamp, width, height, depth) = match mono16_image(Reader::ros1(data.data))
                    {
                        Ok(v) => v,
                        Err(e) => return fail(index, format!("bad depth image: {e}")),
                    };
                    let Some((iw, ih, intrinsics)) = info else {
                        return fail(index, "depth image before any depth camera_info".into());
                    };
                    if (iw, ih) != (width, height) {
                        return fail(
                            index,
                            format!("image is {width}x{height} but camera_info says {iw}x{ih}"),
                        );
                    }
                    let Some(scale) = depth_scale else {
                        return fail(index, "depth image before the Depth_Units option".into());
                    };
                    let mut header =
                        FrameHeader::new(index as u64, width, height, scale, intrinsics, None);
                    header.capture_time_ns = stamp;
                    if !sink.send(Ok(RecordedFrame { header, depth })) {
                        return None;
                    }
                    index += 1;
                }
                None => {}
            }
        }
    }
    Some(index)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_are_recognised_on_any_sensor() {
        assert_eq!(
            classify("/device_0/sensor_0/Depth_0/image/data"),
            Some(Topic::Depth)
        );
        assert_eq!(
            classify("/device_0/sensor_1/Depth_0/info/camera_info"),
            Some(Topic::CameraInfo)
        );
        assert_eq!(
            classify("/device_0/sensor_0/option/Depth_Units/value"),
            Some(Topic::DepthUnits)
        );
        assert_eq!(classify("/device_0/sensor_1/Color_0/image/data"), None);
        assert_eq!(classify("/device_0/sensor_0/Depth_0/image/metadata"), None);
    }
}
