//! What `stiction-sim generate` writes: a capture of simulated D435 frames, `truth.json` and
//! a label PNG for the pile, and, for a removal sequence, the same for every state of the
//! pile as objects are taken out one by one.
//!
//! ```text
//! DIR/capture.stcap      every frame, in order (the project's capture format)
//! DIR/truth.json         the pile as generated (step 0)
//! DIR/labels.png         its noise-free object ids (16-bit; 0 ground, 65535 nothing)
//! DIR/preview.png        for people: the first frame beside the labels in colour
//! DIR/sequence.json      the steps: which object went, which frames show the result
//! DIR/step-NN/truth.json, labels.png, preview.png     after the NNth removal (with --remove-sequence)
//! ```

use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use stiction_client::recording::capture::CaptureWriter;
use stiction_shared::{FrameHeader, Pose};

use crate::catalogue::Catalogue;
use crate::physics::Scene;
use crate::pile::{self, PileError};
use crate::render::{self, Camera, Clean, Noise};
use crate::truth::{self, Truth};

/// What to generate.
#[derive(Debug, Clone)]
pub struct Options {
    /// The pile's seed.
    pub seed: u64,
    /// Objects in the pile.
    pub objects: usize,
    /// Frames rendered of every state of the pile, each with its own noise.
    pub frames: usize,
    /// The camera.
    pub camera: Camera,
    /// The noise model.
    pub noise: Noise,
    /// Whether frames carry the camera pose (`false`: the daemon must find it itself).
    pub pose_known: bool,
    /// Take the objects out one by one (topmost first), rendering after each.
    pub remove_sequence: bool,
    /// Hold-test force cap, N; `None` skips the hold tests.
    pub cap_n: Option<f64>,
    /// Hold-test bisection tolerance, N.
    pub tolerance_n: f64,
}

/// Why a scene could not be written.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// No pile came out of the seed, or a removal left a pile that never settled.
    #[error("{0}")]
    Pile(#[from] PileError),
    /// The camera cannot take a picture.
    #[error("camera: {0}")]
    Camera(String),
    /// Writing failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        source: std::io::Error,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> OutputError + '_ {
    move |source| OutputError::Io {
        path: path.to_owned(),
        source,
    }
}

/// The camera as `truth.json` records it.
#[derive(Debug, Clone, Serialize)]
pub struct CameraTruth {
    /// Size, intrinsics, depth unit and pose.
    #[serde(flatten)]
    pub camera: Camera,
    /// Whether the frames carry this pose.
    pub pose_in_frames: bool,
    /// Label values that are not objects.
    pub label_ground: u16,
    /// See `label_ground`.
    pub label_none: u16,
}

/// One state of the pile in the capture.
#[derive(Debug, Clone, Serialize)]
pub struct Step {
    /// 0 for the pile as generated, k after the kth removal.
    pub step: usize,
    /// The object taken out just before this step (`None` at step 0).
    pub removed: Option<usize>,
    /// Objects left.
    pub objects: Vec<usize>,
    /// The frame sequence numbers (in the capture) that show this state.
    pub frames: Vec<u64>,
    /// Its truth file, relative to the output directory.
    pub truth: String,
    /// What that file holds (the file adds the camera and this step's frames).
    #[serde(skip)]
    pub ground_truth: Truth,
    /// Its label image, relative to the output directory.
    pub labels: String,
}

/// `sequence.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Sequence {
    /// [`crate::truth::SCHEMA`].
    pub schema: &'static str,
    /// The seed.
    pub seed: u64,
    /// The capture file, relative to the output directory.
    pub capture: String,
    /// The camera.
    pub camera: CameraTruth,
    /// Every state, in the order the capture shows them.
    pub steps: Vec<Step>,
}

/// A truth file with the camera and the frames that show it.
#[derive(Debug, Serialize)]
struct StepTruth<'a> {
    #[serde(flatten)]
    truth: &'a Truth,
    step: usize,
    removed_so_far: &'a [usize],
    frames: &'a [u64],
    camera: &'a CameraTruth,
    labels: &'a str,
}

/// The object a robot clearing from the top would take next: the one whose highest point is
/// highest.
pub fn topmost(scene: &Scene) -> Option<usize> {
    scene
        .bodies
        .iter()
        .map(|b| {
            let rb = &scene.world.bodies[b.handle];
            let top = rb
                .colliders()
                .iter()
                .map(|&c| scene.world.colliders[c].compute_aabb().maxs.z)
                .fold(f32::MIN, f32::max);
            (b.id, top)
        })
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(id, _)| id)
}

/// Generates the pile of `options` and writes everything into `dir`; returns the sequence.
pub fn generate(
    catalogue: &Catalogue,
    options: &Options,
    dir: &Path,
) -> Result<Sequence, OutputError> {
    options.camera.check().map_err(OutputError::Camera)?;
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let mut pile = pile::generate(catalogue, options.seed, options.objects)?;
    let cam = options.camera;
    let camera = CameraTruth {
        camera: cam,
        pose_in_frames: options.pose_known,
        label_ground: render::LABEL_GROUND,
        label_none: render::LABEL_NONE,
    };
    let capture_path = dir.join("capture.stcap");
    let mut capture = CaptureWriter::create(&capture_path).map_err(io(&capture_path))?;
    let mut steps = Vec::new();
    let mut removed = Vec::new();
    loop {
        let step = steps.len();
        let clean = render::render(&pile.scene, &cam, options.noise.baseline_m);
        let sub = if step == 0 {
            String::new()
        } else {
            format!("step-{step:02}/")
        };
        std::fs::create_dir_all(dir.join(&sub)).map_err(io(dir))?;
        let (frames, first) = write_frames(&mut capture, &clean, options, step)?;
        if let Some(first) = first {
            let preview = dir.join(format!("{sub}preview.png"));
            render::write_preview(&preview, &clean, &first).map_err(io(&preview))?;
        }
        let labels = format!("{sub}labels.png");
        let labels_path = dir.join(&labels);
        render::write_labels(&labels_path, clean.width, clean.height, &clean.labels)
            .map_err(io(&labels_path))?;
        let t = truth::truth(&pile, options.cap_n, options.tolerance_n);
        let truth_file = format!("{sub}truth.json");
        let truth_path = dir.join(&truth_file);
        let json = serde_json::to_vec_pretty(&StepTruth {
            truth: &t,
            step,
            removed_so_far: &removed,
            frames: &frames,
            camera: &camera,
            labels: &labels,
        })
        .expect("plain data");
        std::fs::write(&truth_path, json).map_err(io(&truth_path))?;
        steps.push(Step {
            step,
            removed: removed.last().copied(),
            objects: pile.scene.bodies.iter().map(|b| b.id).collect(),
            frames,
            truth: truth_file,
            ground_truth: t,
            labels,
        });
        if !options.remove_sequence {
            break;
        }
        let Some(next) = topmost(&pile.scene) else {
            break;
        };
        pile.remove(next)?;
        removed.push(next);
    }
    capture.finish().map_err(io(&capture_path))?;
    let sequence = Sequence {
        schema: truth::SCHEMA,
        seed: options.seed,
        capture: "capture.stcap".into(),
        camera,
        steps,
    };
    let path = dir.join("sequence.json");
    std::fs::write(
        &path,
        serde_json::to_vec_pretty(&sequence).expect("plain data"),
    )
    .map_err(io(&path))?;
    Ok(sequence)
}

/// Frames are stamped as if captured at this rate.
pub const FRAME_RATE_HZ: u64 = 30;

/// Writes `options.frames` noisy frames of `clean`; returns their sequence numbers and the
/// first frame.
fn write_frames(
    capture: &mut CaptureWriter,
    clean: &Clean,
    options: &Options,
    step: usize,
) -> Result<(Vec<u64>, Option<Vec<u16>>), OutputError> {
    let cam = &options.camera;
    let mut sequences = Vec::new();
    let mut first = None;
    for f in 0..options.frames {
        let sequence = capture.frames() as u64 + 1;
        // Independent noise for every frame, reproducible from (seed, step, frame).
        let mut rng = ChaCha8Rng::seed_from_u64(
            options
                .seed
                .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                .wrapping_add(((step as u64) << 32) | f as u64),
        );
        let depth = options.noise.apply(clean, cam, &mut rng);
        let mut header = FrameHeader::new(
            sequence,
            cam.width,
            cam.height,
            cam.depth_unit_m as f32,
            cam.intrinsics(),
            options.pose_known.then_some(cam.world_from_camera),
        );
        header.capture_time_ns = (sequence - 1) * 1_000_000_000 / FRAME_RATE_HZ;
        capture
            .write(&header, &depth)
            .map_err(|source| OutputError::Io {
                path: capture.path().to_owned(),
                source,
            })?;
        sequences.push(sequence);
        first.get_or_insert(depth);
    }
    Ok((sequences, first))
}

/// The default camera: a D435 at [`render::DEFAULT_EYE`] looking at
/// [`render::DEFAULT_TARGET`].
pub fn default_camera() -> Camera {
    Camera::d435(
        render::look_at(render::DEFAULT_EYE, render::DEFAULT_TARGET)
            .expect("the default view is not vertical"),
    )
}

/// Parses `--camera`: six numbers "ex ey ez tx ty tz" (eye and target, m) or seven
/// "tx ty tz qx qy qz qw" (world_from_camera of the optical frame).
pub fn parse_camera_pose(text: &str) -> Result<Pose, String> {
    let values: Vec<f64> = text
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().map_err(|_| format!("'{s}' is not a number")))
        .collect::<Result<_, _>>()?;
    match values[..] {
        [ex, ey, ez, tx, ty, tz] => render::look_at([ex, ey, ez], [tx, ty, tz]),
        [_, _, _, _, _, _, _] => Pose::parse(text),
        _ => Err(format!(
            "expected 6 numbers \"ex ey ez tx ty tz\" (eye, target) or 7 \
             \"tx ty tz qx qy qz qw\" (world_from_camera), got {}",
            values.len()
        )),
    }
}

/// Parses `--intrinsics "W H FX FY PPX PPY"` onto `camera`.
pub fn parse_intrinsics(text: &str, camera: Camera) -> Result<Camera, String> {
    let values: Vec<f64> = text
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().map_err(|_| format!("'{s}' is not a number")))
        .collect::<Result<_, _>>()?;
    let [w, h, fx, fy, ppx, ppy] = values[..] else {
        return Err(format!(
            "expected 6 numbers \"W H FX FY PPX PPY\", got {}",
            values.len()
        ));
    };
    if w.fract() != 0.0
        || h.fract() != 0.0
        || !(1.0..=65535.0).contains(&w)
        || !(1.0..=65535.0).contains(&h)
    {
        return Err(format!(
            "image size {w}x{h} must be whole pixels, 1 to 65535"
        ));
    }
    let camera = Camera {
        width: w as u32,
        height: h as u32,
        fx,
        fy,
        ppx,
        ppy,
        ..camera
    };
    camera.check()?;
    Ok(camera)
}
