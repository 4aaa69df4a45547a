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

use super::ros::Reader;
use super::{FrameSink, RecordedFrame, RecordingError};

/// What a connection carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Topic {
    Depth,
    CameraInfo,
    DepthUnits,
}

fn classify(topic: &str) -> Option<Topic> {
    let rest = topic.strip_prefix("/device_0/sensor_")?;
    let (_, rest) = rest.split_once('/')?;
    match rest {
        "Depth_0/image/data" => Some(Topic::Depth),
        "Depth_0/info/camera_info" => Some(Topic::CameraInfo),
        "option/Depth_Units/value" => Some(Topic::DepthUnits),
        _ => None,
    }
}

/// Checks the bag header.
pub(crate) fn check(path: &Path) -> Result<(), RecordingError> {
    RosBag::new(path)
        .map(drop)
        .map_err(|e| RecordingError::file(path, format!("not a readable ROS1 bag: {e}")))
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

/// Pixels from a ROS1 `sensor_msgs/Image`; returns (capture ns, width, height, depth).
fn image(data: &[u8]) -> Result<(u64, u32, u32, Vec<u16>), String> {
    let mut r = Reader::ros1(data);
    let stamp = r.header()?;
    let height = r.u32()?;
    let width = r.u32()?;
    let encoding = r.string()?.to_owned();
    let big_endian = r.u8()? != 0;
    let step = r.u32()? as usize;
    let pixels = r.blob()?;
    if !matches!(encoding.as_str(), "mono16" | "16UC1") {
        return Err(format!("depth encoding '{encoding}' is not mono16/16UC1"));
    }
    let row = width as usize * 2;
    if step < row || pixels.len() < step * height as usize {
        return Err(format!(
            "{} bytes of pixels with step {step} cannot hold {width}x{height} 16-bit pixels",
            pixels.len()
        ));
    }
    let mut depth = Vec::with_capacity(width as usize * height as usize);
    for y in 0..height as usize {
        let line = &pixels[y * step..y * step + row];
        depth.extend(line.chunks_exact(2).map(|b| {
            let b = [b[0], b[1]];
            if big_endian {
                u16::from_be_bytes(b)
            } else {
                u16::from_le_bytes(b)
            }
        }));
    }
    Ok((stamp, width, height, depth))
}

/// Streams the depth frames of a bag to `sink`.
pub(crate) fn read(path: &Path, sink: &FrameSink) {
    let bag = match RosBag::new(path) {
        Ok(bag) => bag,
        Err(e) => {
            sink.send(Err(RecordingError::file(
                path,
                format!("not a readable ROS1 bag: {e}"),
            )));
            return;
        }
    };
    let mut topics: HashMap<u32, Topic> = HashMap::new();
    let mut info: Option<(u32, u32, Intrinsics)> = None;
    let mut depth_scale: Option<f32> = None;
    let mut index = 0usize;
    let fail = |index: usize, reason: String| {
        sink.send(Err(RecordingError::frame(path, index, reason)));
    };
    for record in bag.chunk_records() {
        let chunk = match record {
            Ok(ChunkRecord::Chunk(chunk)) => chunk,
            Ok(ChunkRecord::IndexData(_)) => continue,
            Err(e) => return fail(index, format!("the bag is damaged or cut short here: {e}")),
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
                Err(e) => return fail(index, format!("the bag is damaged or cut short here: {e}")),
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
                    let (stamp, width, height, depth) = match image(data.data) {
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
                        return;
                    }
                    index += 1;
                }
                None => {}
            }
        }
    }
    if index == 0 {
        fail(
            0,
            "the bag holds no depth frames (no /device_0/sensor_N/Depth_0/image/data)".into(),
        );
    }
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
