//! `stiction analyze`: the daemon's perception and mechanics run offline on a recording,
//! printed as a table or as the `stiction.model/1` JSON of INTERFACES.md.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde_json::{Value, json};
use stiction_service::mechanics::{Assessment, Limits, MechanicsParams};
use stiction_service::perception::contacts::{self, ObjectContact, With};
use stiction_service::perception::deproject::RayTable;
use stiction_service::perception::objects::{Object, Shape};
use stiction_service::perception::segment::{GROUND, NONE};
use stiction_service::perception::{self, Analysis, PerceptionParams};
use stiction_service::pile::{self, PileMechanics};
use stiction_shared::{FrameHeader, PoseSetting};

use crate::recording::{self, RecordingError};

/// The schema of the JSON output.
pub const SCHEMA: &str = "stiction.model/1";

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
    /// The mechanics parameters (the model, the cap, the search).
    pub mechanics: MechanicsParams,
    /// The end effector's limits.
    pub limits: Limits,
    /// Also report the effort along these unit directions, world frame.
    pub along: Vec<[f64; 3]>,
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
    /// Every object's extraction.
    pub mechanics: PileMechanics,
    /// The mechanics' force cap, N.
    pub cap_n: f64,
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
    let mechanics = pile::assess(
        &analysis,
        &options.mechanics,
        &options.limits,
        &options.along,
    );
    Ok(Report {
        path: path.clone(),
        frames: frames.len(),
        header,
        mechanics,
        cap_n: options.mechanics.cap_n,
        analysis,
        total_ms: started.elapsed().as_secs_f64() * 1e3,
    })
}

fn contact_json(c: &ObjectContact) -> Value {
    let with = match c.with {
        With::Ground => json!("ground"),
        With::Object(l) => json!(l),
    };
    json!({
        "with": with,
        "kind": c.kind().name(),
        "point": mean(&c.points),
        "points": c.points,
        "normal": c.normal,
    })
}

fn shape_json(o: &Object) -> Value {
    match o.shape {
        Shape::Cuboid => json!({"kind": "cuboid", "size": o.box_size, "roundness": o.roundness}),
        Shape::Cylinder { radius_m, length_m } => json!({
            "kind": "cylinder",
            "radius_m": radius_m,
            "length_m": length_m,
            "axis": [o.box_axes[0][0], o.box_axes[0][1], 0.0],
            "roundness": o.roundness,
        }),
    }
}

/// The mean of `points` (a contact patch's centre).
pub fn mean(points: &[[f64; 3]]) -> [f64; 3] {
    let n = points.len().max(1) as f64;
    [0, 1, 2].map(|k| points.iter().map(|p| p[k]).sum::<f64>() / n)
}

/// Why an assessed object has no effort, or `None` when it has one.
fn no_effort_reason(a: &Assessment, cap_n: f64) -> Option<String> {
    a.newtons[1]
        .is_none()
        .then(|| format!("held beyond the cap of {cap_n} N in every direction sampled"))
}

impl Report {
    fn object_json(&self, k: usize, o: &Object) -> Value {
        let a = &self.analysis;
        let m = &self.mechanics;
        let contacts: Vec<Value> = contacts::seen_from(&a.contacts, o.label)
            .map(|c| contact_json(&c))
            .collect();
        let mut out = json!({
            "id": o.label,
            "pixels": o.pixels,
            "centroid": o.centroid,
            "centre_of_mass": o.centre_of_mass,
            "extent": o.box_size,
            "shape": shape_json(o),
            "volume_m3": o.volume_m3,
            "mass_kg": {"min": o.mass_kg[0], "expected": o.mass_kg[1], "max": o.mass_kg[2]},
            "hidden": o.hidden,
            "seen_m2": o.seen_m2,
            "grown": o.grown,
            "contacts": contacts,
        });
        let cap_n = self.cap_n;
        match &m.assessments[k] {
            Ok(e) => {
                let label = |i: usize| m.labels[i];
                out["effort"] = json!({
                    "newtons": e.newtons[1],
                    "min": e.newtons[0],
                    "max": e.newtons[2],
                    "direction": e.direction,
                    "model": e.model.name(),
                    "torque_nm": e.torque_nm,
                    "relaxed": e.relaxed,
                    "partly_seen": e.partly_seen,
                    "unbalanced": e.unbalanced.map(label),
                    "held": e.held.iter().map(|&i| label(i)).collect::<Vec<_>>(),
                    "marginal": e.marginal,
                    "solves": e.manifold.solves,
                });
                if let Some(why) = no_effort_reason(e, cap_n) {
                    out["effort_reason"] = json!(why);
                } else if e.relaxed {
                    out["effort_reason"] = json!(format!(
                        "the pile as perceived cannot stand (most imbalance on object {}): \
                         relaxed, an estimate only",
                        e.unbalanced.map(label).unwrap_or(o.label)
                    ));
                } else if e.partly_seen {
                    out["effort_reason"] = json!(format!(
                        "only partly seen ({:.0} % of its outline out of view, {:.3} m² of its \
                         top seen): its size and what rests on it are unknown, an estimate only",
                        100.0 * o.hidden,
                        o.seen_m2
                    ));
                } else if e.marginal {
                    out["effort_reason"] = json!(
                        "its least effort is a small share of its weight: as perceived it \
                         stands on a knife edge, more likely a perception error than the pile"
                    );
                } else if !e.held.is_empty() {
                    let held: Vec<String> = e.held.iter().map(|&i| label(i).to_string()).collect();
                    out["effort_reason"] = json!(format!(
                        "object(s) {} cannot stand as perceived and are assumed held in place \
                         by something unseen",
                        held.join(", ")
                    ));
                }
                out["along"] = json!(
                    e.along
                        .iter()
                        .map(|s| json!({"direction": s.direction, "newtons": s.newtons}))
                        .collect::<Vec<_>>()
                );
                out["feasible"] = json!(e.feasible(&m.limits));
            }
            Err(err) => {
                out["effort"] = Value::Null;
                out["effort_reason"] = json!(err.to_string());
                out["along"] = json!([]);
                out["feasible"] = json!(false);
            }
        }
        out
    }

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
            "objects": a.objects.iter().enumerate().map(|(k, o)| self.object_json(k, o)).collect::<Vec<_>>(),
            "best": self.mechanics.best().map(|b| json!({
                "object": self.mechanics.labels[b.target],
                "direction": b.direction,
                "newtons": b.newtons[1],
                "max_newtons": b.newtons[2],
                "torque_nm": b.torque_nm,
            })),
            "limits": {"max_force_n": self.mechanics.limits.max_force_n, "max_torque_nm": self.mechanics.limits.max_torque_nm},
            "timings_ms": {
                "perception": perception_ms,
                "stages": a.timings.iter().map(|(n, d)| (n.to_string(), json!(d.as_secs_f64() * 1e3))).collect::<serde_json::Map<_, _>>(),
                "mechanics": self.mechanics.elapsed.as_secs_f64() * 1e3,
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
            "{:>4} {:>7} {:>8} {:>20} {:>16} {:>9} {:>17} {:>21} {:>18} {:>8} {:>8}\n",
            "id",
            "pixels",
            "shape",
            "centre of mass m",
            "extent m",
            "volume l",
            "mass kg",
            "effort N",
            "direction",
            "contacts",
            "feasible"
        );
        let m = &self.mechanics;
        for (k, o) in a.objects.iter().enumerate() {
            let touching = contacts::seen_from(&a.contacts, o.label).count();
            let (effort, direction, feasible) = match &m.assessments[k] {
                Ok(e) => {
                    let n = |v: Option<f64>| v.map_or("held".to_string(), |v| format!("{v:.1}"));
                    let d = e.direction;
                    (
                        format!(
                            "{}/{}/{}{}",
                            n(e.newtons[0]),
                            n(e.newtons[1]),
                            n(e.newtons[2]),
                            if e.relaxed {
                                "!"
                            } else if e.partly_seen {
                                "?"
                            } else if e.marginal {
                                "*"
                            } else if !e.held.is_empty() {
                                "~"
                            } else {
                                ""
                            }
                        ),
                        format!("{:.2} {:.2} {:.2}", d[0], d[1], d[2]),
                        if e.feasible(&m.limits) { "yes" } else { "no" },
                    )
                }
                Err(_) => ("error".to_string(), "-".to_string(), "no"),
            };
            let c = o.centre_of_mass;
            out += &format!(
                "{:>4} {:>7} {:>8} {:>20} {:>16} {:>9.2} {:>17} {:>21} {:>18} {:>8} {:>8}\n",
                o.label,
                o.pixels,
                o.shape.name(),
                format!("{:.3} {:.3} {:.3}", c[0], c[1], c[2]),
                format!(
                    "{:.2} {:.2} {:.2}",
                    o.box_size[0], o.box_size[1], o.box_size[2]
                ),
                o.volume_m3 * 1e3,
                format!(
                    "{:.1}/{:.1}/{:.1}",
                    o.mass_kg[0], o.mass_kg[1], o.mass_kg[2]
                ),
                effort,
                direction,
                touching,
                feasible,
            );
        }
        let model = m
            .assessments
            .iter()
            .find_map(|a| a.as_ref().ok().map(|a| a.model.name()))
            .unwrap_or("-");
        out += &format!(
            "efforts: least over all directions at the min/expected/max mass ({model} model; \
             ! = the pile as perceived cannot stand, relaxed; ? = only partly seen; ~ = a neighbour \
             that cannot stand as perceived is assumed held; * = on a knife edge as perceived); limits {:.0} N, {:.1} N·m\n",
            m.limits.max_force_n, m.limits.max_torque_nm
        );
        for (k, e) in m.assessments.iter().enumerate() {
            if let Err(err) = e {
                out += &format!("object {}: {err}\n", m.labels[k]);
            }
        }
        out += &match m.best() {
            Some(b) => {
                let d = b.direction;
                format!(
                    "best: object {} along [{:.2} {:.2} {:.2}], {:.1} N (up to {:.1} N)\n",
                    m.labels[b.target],
                    d[0],
                    d[1],
                    d[2],
                    b.newtons[1].unwrap_or(f64::NAN),
                    b.newtons[2].unwrap_or(f64::NAN)
                )
            }
            None => "best: none within the limits\n".to_string(),
        };
        out += &format!(
            "perception {:.1} ms ({}), mechanics {:.1} ms\n",
            a.timings
                .iter()
                .map(|(_, d)| d.as_secs_f64() * 1e3)
                .sum::<f64>(),
            a.timings
                .iter()
                .map(|(n, d)| format!("{n} {:.1}", d.as_secs_f64() * 1e3))
                .collect::<Vec<_>>()
                .join(", "),
            m.elapsed.as_secs_f64() * 1e3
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
