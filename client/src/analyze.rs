//! `stiction analyze`: the daemon's perception run offline on a recording, printed as a
//! table or as the `stiction.model/1` JSON of INTERFACES.md.
//!
//! Mechanics (issue 5) is not built yet: every object's `effort` is `null` with the reason,
//! `contacts` and `along` are empty, `feasible` and `best` are `null`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde_json::{Value, json};
use stiction_service::perception::deproject::RayTable;
use stiction_service::perception::objects::Object;
use stiction_service::perception::segment::{GROUND, NONE};
use stiction_service::perception::{self, Analysis, PerceptionParams};
use stiction_shared::{FrameHeader, PoseSetting};

use crate::recording::{self, RecordingError};

/// The schema of the JSON output.
pub const SCHEMA: &str = "stiction.model/1";
/// Why an object has no effort yet.
pub const NO_MECHANICS: &str = "mechanics is not built yet (issue 5)";

/// What to analyse and how.
#[derive(Debug, Clone)]
pub struct AnalyzeOptions {
    /// The recording.
    pub recording: PathBuf,
    /// Fuse the first this many frames (1..=32).
    pub frames: usize,
    /// The camera pose: from the command line, else the frames', else the config's.
    pub pose: Option<PoseSetting>,
    /// The config's pose, used when neither the command line nor the frames give one.
    pub config_pose: PoseSetting,
    /// The perception parameters.
    pub params: PerceptionParams,
}

/// Why an analysis failed.
#[derive(Debug, thiserror::Error)]
pub enum AnalyzeError {
    /// The recording cannot be read.
    #[error(transparent)]
    Recording(#[from] RecordingError),
    /// The recording has fewer frames than asked for.
    #[error("{path}: has {found} frame(s), {wanted} asked for")]
    TooFewFrames {
        /// The recording.
        path: PathBuf,
        /// Frames in it.
        found: usize,
        /// Frames asked for.
        wanted: usize,
    },
    /// A frame differs from the first in size or intrinsics.
    #[error(
        "{path}: frame {index} has another size or intrinsics than the first: frames of different cameras cannot be fused"
    )]
    Mismatch {
        /// The recording.
        path: PathBuf,
        /// The frame's index.
        index: usize,
    },
    /// The frame's intrinsics cannot be deprojected.
    #[error("{path}: frame 0: {reason}")]
    Intrinsics {
        /// The recording.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// Perception failed on the frames.
    #[error("{path}: {reason}")]
    Perception {
        /// The recording.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// One analysis, ready to print.
#[derive(Debug)]
pub struct Report {
    /// What was analysed.
    pub path: PathBuf,
    /// Frames fused.
    pub frames: usize,
    /// The header of the first frame (with the pose used, if fixed).
    pub header: FrameHeader,
    /// The result.
    pub analysis: Analysis,
    /// Wall time of the analysis, ms.
    pub total_ms: f64,
}

/// Reads the first `options.frames` frames of the recording and analyses them.
pub fn analyze(options: &AnalyzeOptions) -> Result<Report, AnalyzeError> {
    let path = &options.recording;
    let mut frames = Vec::with_capacity(options.frames);
    for frame in recording::open(path)?.take(options.frames) {
        frames.push(frame?);
    }
    if frames.len() < options.frames {
        return Err(AnalyzeError::TooFewFrames {
            path: path.clone(),
            found: frames.len(),
            wanted: options.frames,
        });
    }
    let mut header = frames[0].header;
    for (index, f) in frames.iter().enumerate() {
        let h = &f.header;
        if (h.width, h.height, h.intrinsics, h.depth_scale_m)
            != (
                header.width,
                header.height,
                header.intrinsics,
                header.depth_scale_m,
            )
        {
            return Err(AnalyzeError::Mismatch {
                path: path.clone(),
                index,
            });
        }
    }
    // The pose: the command line's, else the frame's, else the config's ("auto": none).
    let pose = match &options.pose {
        Some(setting) => setting.fixed(),
        None => header.pose().or_else(|| options.config_pose.fixed()),
    };
    header.pose_known = u32::from(pose.is_some());
    if let Some(pose) = pose {
        header.world_from_camera = pose;
    }
    let started = Instant::now();
    let rays = RayTable::new(&header.intrinsics, header.width, header.height).map_err(|e| {
        AnalyzeError::Intrinsics {
            path: path.clone(),
            reason: e.to_string(),
        }
    })?;
    let depth: Vec<&[u16]> = frames.iter().map(|f| f.depth.as_slice()).collect();
    let analysis = perception::analyze(&depth, &header, &rays, &options.params).map_err(|e| {
        AnalyzeError::Perception {
            path: path.clone(),
            reason: e.to_string(),
        }
    })?;
    Ok(Report {
        path: path.clone(),
        frames: frames.len(),
        header,
        analysis,
        total_ms: started.elapsed().as_secs_f64() * 1e3,
    })
}

fn object_json(o: &Object) -> Value {
    json!({
        "id": o.label,
        "pixels": o.pixels,
        "centroid": o.centroid,
        "extent": o.box_size,
        "volume_m3": o.volume_m3,
        "mass_kg": {"min": o.mass_kg[0], "expected": o.mass_kg[1], "max": o.mass_kg[2]},
        "effort": Value::Null,
        "effort_reason": NO_MECHANICS,
        "along": [],
        "contacts": [],
        "feasible": Value::Null,
    })
}

impl Report {
    /// The `stiction.model/1` JSON.
    pub fn json(&self) -> Value {
        let a = &self.analysis;
        let pose = a.world_from_camera.to_pose();
        let perception_ms: f64 = a.timings.iter().map(|(_, d)| d.as_secs_f64() * 1e3).sum();
        json!({
            "schema": SCHEMA,
            "source": {
                "path": self.path.display().to_string(),
                "frames_used": self.frames,
                "width": self.header.width,
                "height": self.header.height,
            },
            "world_from_camera": {
                "translation": pose.translation,
                "rotation_xyzw": pose.rotation_xyzw,
            },
            "support_plane": {"normal": a.ground.normal, "offset": a.ground.offset},
            "objects": a.objects.iter().map(object_json).collect::<Vec<_>>(),
            "best": Value::Null,
            "timings_ms": {
                "perception": perception_ms,
                "stages": a.timings.iter().map(|(n, d)| (n.to_string(), json!(d.as_secs_f64() * 1e3))).collect::<serde_json::Map<_, _>>(),
                "mechanics": Value::Null,
                "total": self.total_ms,
            },
        })
    }

    /// The human table.
    pub fn table(&self) -> String {
        let a = &self.analysis;
        let mut out = format!(
            "{}: {} frame(s) {}x{}, {} object(s), support plane n = [{:.3}, {:.3}, {:.3}], \
             pose {}\n",
            self.path.display(),
            self.frames,
            self.header.width,
            self.header.height,
            a.objects.len(),
            a.ground.normal[0],
            a.ground.normal[1],
            a.ground.normal[2],
            if self.header.pose().is_some() {
                "given"
            } else {
                "auto (from the support plane)"
            },
        );
        out += &format!(
            "{:>4} {:>7} {:>24} {:>20} {:>10} {:>22}\n",
            "id", "pixels", "centroid m", "extent m", "volume l", "mass kg (min/exp/max)"
        );
        for o in &a.objects {
            out += &format!(
                "{:>4} {:>7} {:>24} {:>20} {:>10.2} {:>22}\n",
                o.label,
                o.pixels,
                format!(
                    "{:.3} {:.3} {:.3}",
                    o.centroid[0], o.centroid[1], o.centroid[2]
                ),
                format!(
                    "{:.2} {:.2} {:.2}",
                    o.box_size[0], o.box_size[1], o.box_size[2]
                ),
                o.volume_m3 * 1e3,
                format!(
                    "{:.1}/{:.1}/{:.1}",
                    o.mass_kg[0], o.mass_kg[1], o.mass_kg[2]
                ),
            );
        }
        out += &format!(
            "efforts: {NO_MECHANICS}\nperception {:.1} ms ({})\n",
            a.timings
                .iter()
                .map(|(_, d)| d.as_secs_f64() * 1e3)
                .sum::<f64>(),
            a.timings
                .iter()
                .map(|(n, d)| format!("{n} {:.1}", d.as_secs_f64() * 1e3))
                .collect::<Vec<_>>()
                .join(", ")
        );
        out
    }

    /// Writes the labels as a 16-bit PNG the size of the depth image: pixel = object id,
    /// 0 = ground or none.
    pub fn write_labels(&self, path: &Path) -> std::io::Result<()> {
        let labels = &self.analysis.segmentation.labels;
        let mut bytes = Vec::with_capacity(labels.len() * 2);
        for &l in labels {
            let v = if l == GROUND || l == NONE {
                0
            } else {
                l.min(u16::MAX as u32) as u16
            };
            bytes.extend(v.to_be_bytes());
        }
        let file = std::io::BufWriter::new(std::fs::File::create(path)?);
        let mut encoder = png::Encoder::new(file, self.header.width, self.header.height);
        encoder.set_color(png::ColorType::Grayscale);
        encoder.set_depth(png::BitDepth::Sixteen);
        let mut writer = encoder.write_header().map_err(std::io::Error::other)?;
        writer
            .write_image_data(&bytes)
            .map_err(std::io::Error::other)?;
        Ok(())
    }
}
