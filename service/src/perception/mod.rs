//! Perception: from a depth frame to objects with mass and contacts, as a sequence of plain
//! stages over plain data, each with its parameters in one `…Params` struct of the config.
//!
//! The stages, in the order [`analyze`] runs them:
//! * [`fuse`]: temporal fusion of frames of a still scene;
//! * [`segment::smooth`]: edge-preserving smoothing of the depth;
//! * [`deproject`]: pixels to points, exactly as librealsense does it, every distortion model;
//! * [`world`]: the camera frame to the world frame, from a known pose or found from the
//!   ground (`auto`);
//! * [`plane`]: the support plane;
//! * cropping to the [`Workspace`];
//! * [`segment`]: normals, creases and regions: the object candidates;
//! * [`objects`]: per object, principal axes, an oriented box, a cuboid or cylinder fit,
//!   volume and mass;
//! * [`contacts`]: the contacts between objects and with the ground.

use std::time::{Duration, Instant};

use serde::Deserialize;
use stiction_shared::FrameHeader;

pub mod contacts;
pub mod deproject;
pub mod fuse;
mod merge;
pub mod objects;
pub mod plane;
pub mod region;
pub mod segment;
pub mod world;

use contacts::{ContactParams, ObjectContact};
use deproject::RayTable;
use fuse::{FuseError, FusionParams};
use objects::{Column, Object, ObjectParams};
use plane::{Plane, PlaneError, PlaneParams};
use segment::{SegmentParams, Segmentation, View};
use world::Transform;

/// The depth camera's noise, which sets the tolerances of every stage (`[perception.noise]`).
///
/// A stereo camera's depth error grows with the square of the range:
/// σ(z) = z² · subpixel / (fx · baseline). The defaults are a D435's.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseModel {
    /// Subpixel disparity error of the stereo match.
    pub subpixel: f64,
    /// Distance between the stereo imagers, m.
    pub baseline_m: f64,
}

impl Default for NoiseModel {
    fn default() -> Self {
        Self {
            subpixel: 0.08,
            baseline_m: 0.05,
        }
    }
}

impl NoiseModel {
    /// σ of the depth at range `z_m` for a camera of focal length `fx` pixels, m.
    pub fn sigma_m(&self, z_m: f64, fx: f64) -> f64 {
        z_m * z_m * self.subpixel / (fx * self.baseline_m)
    }
}

/// The box of the world the pile is in (`[perception.workspace]`); points outside are
/// ignored. World frame, m.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Workspace {
    /// The lower corner.
    pub min_m: [f64; 3],
    /// The upper corner.
    pub max_m: [f64; 3],
}

impl Default for Workspace {
    fn default() -> Self {
        Self {
            min_m: [-1.5, -1.5, -0.2],
            max_m: [1.5, 1.5, 1.5],
        }
    }
}

impl Workspace {
    /// Whether `p` is inside.
    pub fn contains(&self, p: [f32; 3]) -> bool {
        // Every axis tested (no early exit), so that loops over points vectorise; NaN fails.
        (0..3).fold(true, |inside, k| {
            let x = p[k] as f64;
            inside & (x >= self.min_m[k]) & (x <= self.max_m[k])
        })
    }
}

/// Every perception parameter (`[perception]`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PerceptionParams {
    /// The camera's noise.
    pub noise: NoiseModel,
    /// Temporal fusion.
    pub fusion: FusionParams,
    /// The support plane.
    pub plane: PlaneParams,
    /// The workspace box.
    pub workspace: Workspace,
    /// Segmentation.
    pub segment: SegmentParams,
    /// Per-object fits, volume and mass.
    pub objects: ObjectParams,
    /// Contacts between objects and with the ground.
    pub contacts: ContactParams,
}

impl PerceptionParams {
    /// These parameters as `frames` fused frames are perceived with: the segmentation's
    /// smoothing radius as [`FusionParams::smoothing_radius`] has it (and every tolerance
    /// that counts on the smoothing with it).
    pub fn for_frames(&self, frames: usize) -> Self {
        let mut params = *self;
        params.segment.smoothing_radius = self
            .fusion
            .smoothing_radius(self.segment.smoothing_radius, frames);
        params
    }

    /// Checks every value's range; on failure, the key's path under `[perception]` and why.
    pub fn check(&self) -> Result<(), (String, String)> {
        fn within(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), (String, String)> {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err((
                    key.into(),
                    format!("must be between {lo} and {hi}, got {v}"),
                ))
            }
        }
        let n = &self.noise;
        within("noise.subpixel", n.subpixel, 1e-4, 10.0)?;
        within("noise.baseline_m", n.baseline_m, 1e-3, 1.0)?;
        let f = &self.fusion;
        within("fusion.outlier_sigmas", f.outlier_sigmas, 0.5, 100.0)?;
        within("fusion.min_agreeing", f.min_agreeing, 0.0, 1.0)?;
        within("fusion.noise_exponent", f.noise_exponent, 0.0, 0.5)?;
        let p = &self.plane;
        within("plane.iterations", p.iterations as f64, 1.0, 100_000.0)?;
        within("plane.stride", p.stride as f64, 1.0, 1000.0)?;
        within("plane.sample_stride", p.sample_stride as f64, 1.0, 1000.0)?;
        within("plane.inlier_sigmas", p.inlier_sigmas, 0.1, 100.0)?;
        within("plane.min_inlier_m", p.min_inlier_m, 0.0, 1.0)?;
        within("plane.max_tilt_deg", p.max_tilt_deg, 0.0, 90.0)?;
        within("plane.min_support", p.min_support, 0.0, 1.0)?;
        let w = &self.workspace;
        for k in 0..3 {
            if !(w.min_m[k].is_finite() && w.max_m[k].is_finite() && w.min_m[k] < w.max_m[k]) {
                return Err((
                    "workspace".into(),
                    format!(
                        "min_m must be below max_m on every axis, got {:?} and {:?}",
                        w.min_m, w.max_m
                    ),
                ));
            }
        }
        let s = &self.segment;
        within(
            "segment.smoothing_radius",
            s.smoothing_radius as f64,
            0.0,
            10.0,
        )?;
        within("segment.smoothing_sigmas", s.smoothing_sigmas, 0.1, 100.0)?;
        within("segment.step", s.step as f64, 1.0, 20.0)?;
        within("segment.normal_radius", s.normal_radius as f64, 0.0, 10.0)?;
        within("segment.ground_sigmas", s.ground_sigmas, 0.0, 100.0)?;
        within("segment.ground_min_m", s.ground_min_m, 0.0, 1.0)?;
        within("segment.jump_sigmas", s.jump_sigmas, 0.0, 100.0)?;
        within("segment.jump_slope", s.jump_slope, 0.0, 100.0)?;
        within("segment.crease_deg", s.crease_deg, 0.0, 180.0)?;
        within(
            "segment.crease_concavity",
            s.crease_concavity as f64,
            0.0,
            2.0,
        )?;
        within("segment.min_area_m2", s.min_area_m2, 0.0, 10.0)?;
        within("segment.merge_concavity", s.merge_concavity, -2.0, 2.0)?;
        within("segment.merge_rise", s.merge_rise, 0.0, 1.0)?;
        within(
            "segment.merge_min_pairs",
            s.merge_min_pairs as f64,
            1.0,
            1e9,
        )?;
        within(
            "segment.parts_parallel_deg",
            s.parts_parallel_deg,
            0.0,
            90.0,
        )?;
        within("segment.parts_end_m", s.parts_end_m, 0.0, 10.0)?;
        within("segment.parts_max_gap_m", s.parts_max_gap_m, 0.0, 10.0)?;
        within(
            "segment.parts_min_length_m",
            s.parts_min_length_m,
            0.0,
            100.0,
        )?;
        within("segment.parts_slender", s.parts_slender, 1.0, 100.0)?;
        within("segment.parts_exact_deg", s.parts_exact_deg, 0.0, 90.0)?;
        within("segment.parts_round_share", s.parts_round_share, 0.0, 1.0)?;
        within("segment.absorb_area_m2", s.absorb_area_m2, 0.0, 10.0)?;
        within("segment.absorb_gap_m", s.absorb_gap_m, 0.0, 1.0)?;
        within("segment.bridge_max_gap_m", s.bridge_max_gap_m, 0.0, 10.0)?;
        within("segment.bridge_deg", s.bridge_deg, 0.0, 90.0)?;
        within("segment.bridge_plane_m", s.bridge_plane_m, 0.0, 1.0)?;
        within("segment.bridge_flat_m", s.bridge_flat_m, 0.0, 10.0)?;
        let o = &self.objects;
        let [lo, mid, hi] = o.density_kg_m3;
        if !(lo > 0.0 && lo <= mid && mid <= hi && hi.is_finite()) {
            return Err((
                "objects.density_kg_m3".into(),
                format!(
                    "must be [lowest, expected, highest] with 0 < lowest <= expected <= highest, got {:?}",
                    o.density_kg_m3
                ),
            ));
        }
        within("objects.grid_m", o.grid_m, 1e-3, 1.0)?;
        within("objects.hidden_widths", o.hidden_widths, 0.0, 100.0)?;
        within("objects.slab_percentile", o.slab_percentile, 0.0, 100.0)?;
        within("objects.slab_min_m", o.slab_min_m, 0.0, 1.0)?;
        within("objects.carve_margin_m", o.carve_margin_m, 0.0, 1.0)?;
        within("objects.hidden_reach", o.hidden_reach, 0.0, 10.0)?;
        within("objects.shadow_px", o.shadow_px as f64, 0.0, 64.0)?;
        if o.carve_edge_px > 64 {
            return Err((
                "objects.carve_edge_px".into(),
                format!("must be at most 64, got {}", o.carve_edge_px),
            ));
        }
        within(
            "objects.cylinder_roundness",
            o.cylinder_roundness,
            0.0,
            10.0,
        )?;
        within(
            "objects.cylinder_sloped_share",
            o.cylinder_sloped_share,
            0.0,
            1.0,
        )?;
        let [b0, b1] = o.volume_band;
        if !(b0 > 0.0 && b0 <= 1.0 && b1 >= 1.0 && b1.is_finite()) {
            return Err((
                "objects.volume_band".into(),
                format!(
                    "must be [low, high] with 0 < low <= 1 <= high, got {:?}",
                    o.volume_band
                ),
            ));
        }
        self.contacts
            .check()
            .map_err(|(key, why)| (format!("contacts.{key}"), why))
    }
}

/// Why a frame could not be analysed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PerceptionError {
    /// The frames could not be fused.
    #[error("cannot fuse the frames: {0}")]
    Fuse(#[from] FuseError),
    /// No support plane was found.
    #[error("no support plane: {0}")]
    Plane(#[from] PlaneError),
    /// The ray table is for another camera.
    #[error("the ray table is for another camera or size than the frame's")]
    Rays,
    /// The model a region is perceived again in is of another image size than the frame.
    #[error("the model to perceive a region again in is of another image size than the frame")]
    Prior,
}

/// What one analysis found.
#[derive(Debug, Clone)]
pub struct Analysis {
    /// The pose used (the frame's, or found from the ground).
    pub world_from_camera: Transform,
    /// The support plane, world frame.
    pub ground: Plane,
    /// Smoothed depth, m (NaN = no data).
    pub depth_m: Vec<f32>,
    /// The points, world frame (NaN = no data).
    pub points: Vec<[f32; 3]>,
    /// Per-pixel unit normals of the object candidates, world frame (NaN elsewhere).
    pub normals: Vec<[f32; 3]>,
    /// Labels per pixel.
    pub segmentation: Segmentation,
    /// The objects.
    pub objects: Vec<Object>,
    /// Their volume columns.
    pub columns: Vec<Column>,
    /// Their contacts, each touching pair once.
    pub contacts: Vec<ObjectContact>,
    /// Time per stage.
    pub timings: Vec<(&'static str, Duration)>,
}

/// Time per stage, lap by lap.
struct Laps {
    clock: Instant,
    timings: Vec<(&'static str, Duration)>,
}

impl Laps {
    fn start() -> Self {
        Self {
            clock: Instant::now(),
            timings: Vec::new(),
        }
    }

    /// Ends the stage `name`.
    fn lap(&mut self, name: &'static str) {
        let now = Instant::now();
        self.timings.push((name, now - self.clock));
        self.clock = now;
    }
}

/// The stages up to the world frame: smoothed depth, world points, which of them are in
/// the workspace, and the view they were seen in.
struct Cloud {
    world_from_camera: Transform,
    depth_m: Vec<f32>,
    points: Vec<[f32; 3]>,
    view: View,
}

/// Fuses and smooths `frames`, and deprojects them into the world frame: by the header's
/// pose, else by `known` (the pose of an earlier analysis of the same view), else found
/// from the ground.
fn cloud(
    frames: &[&[u16]],
    header: &FrameHeader,
    rays: &RayTable,
    params: &PerceptionParams,
    known: Option<Transform>,
    laps: &mut Laps,
) -> Result<Cloud, PerceptionError> {
    if !rays.matches(&header.intrinsics, header.width, header.height) {
        return Err(PerceptionError::Rays);
    }
    let fx = header.intrinsics.fx as f64;
    let raw = fuse::fuse(
        frames,
        header.depth_scale_m,
        fx,
        &params.noise,
        &params.fusion,
    )?;
    laps.lap("fuse");
    let view = View {
        width: header.width as usize,
        height: header.height as usize,
        fx,
        eye: [0.0; 3],
        noise: params.noise,
        noise_shrink: params.fusion.noise_shrink(frames.len()),
    };
    let seg = &params.segment;
    let depth_m = segment::smooth(
        &raw.depth_m,
        &view,
        seg.smoothing_radius,
        seg.smoothing_sigmas,
    );
    laps.lap("smooth");
    in_world(depth_m, header, rays, params, known, view, laps)
}

/// The cloud of smoothed `depth_m` seen in `view`: deprojected, and put in the world frame
/// as [`cloud`] says.
fn in_world(
    depth_m: Vec<f32>,
    header: &FrameHeader,
    rays: &RayTable,
    params: &PerceptionParams,
    known: Option<Transform>,
    mut view: View,
    laps: &mut Laps,
) -> Result<Cloud, PerceptionError> {
    let mut points = Vec::new();
    rays.deproject_m(&depth_m, &mut points);
    laps.lap("deproject");
    let world_from_camera = match (header.pose(), known) {
        (Some(pose), _) => Transform::from_pose(&pose),
        (None, Some(known)) => known,
        (None, None) => {
            let fit = plane::fit(
                &points,
                [0.0; 3],
                None,
                view.fx,
                &params.noise,
                &params.plane,
            )?;
            world::auto_world_from_camera(&fit.plane)
        }
    };
    world_from_camera.apply_all(&mut points);
    view.eye = world_from_camera.apply([0.0; 3]);
    laps.lap("world");
    Ok(Cloud {
        world_from_camera,
        depth_m,
        points,
        view,
    })
}

/// The points inside the workspace (the others NaN), and which they are.
fn crop(points: &[[f32; 3]], workspace: &Workspace) -> (Vec<bool>, Vec<[f32; 3]>) {
    // (A point without data, NaN, is in no box.) Two passes without branches, where one
    // unzipping pass took 1.2 ms at 848×480.
    let inside: Vec<bool> = points.iter().map(|&p| workspace.contains(p)).collect();
    let cropped = points
        .iter()
        .zip(&inside)
        .map(|(&p, &keep)| if keep { p } else { [f32::NAN; 3] })
        .collect();
    (inside, cropped)
}

/// The stages after segmentation: the objects, their contacts, and what of them is hidden.
fn finish(
    cloud: Cloud,
    ground: Plane,
    normals: Vec<[f32; 3]>,
    segmentation: Segmentation,
    params: &PerceptionParams,
    mut laps: Laps,
) -> Analysis {
    let Cloud {
        world_from_camera,
        depth_m,
        points,
        view,
    } = cloud;
    let sight = objects::Sight {
        eye: view.eye,
        depth_m: &depth_m,
        width: view.width,
        normals: &normals,
    };
    let (mut objects, columns) = objects::describe(
        &segmentation,
        &points,
        &ground,
        Some(sight),
        &params.objects,
    );
    laps.lap("objects");
    let contacts = contacts::find(
        &segmentation.labels,
        &points,
        &normals,
        view.width,
        &objects,
        &columns,
        &ground,
        &params.contacts,
    );
    laps.lap("contacts");
    let touching: rustc_hash::FxHashSet<(u32, u32)> = contacts
        .iter()
        .filter_map(|c| match c.with {
            contacts::With::Object(m) => Some((c.object.min(m), c.object.max(m))),
            contacts::With::Ground => None,
        })
        .collect();
    let hidden = objects::hidden_shares(
        &segmentation.labels,
        &depth_m,
        view.width,
        segmentation.count,
        params.objects.occluder_step_m,
        params.objects.shadow_px,
        &|a, b| touching.contains(&(a.min(b), a.max(b))),
    );
    for o in &mut objects {
        o.hidden = hidden.get(o.label as usize).copied().unwrap_or(0.0);
    }
    laps.lap("hidden");
    Analysis {
        world_from_camera,
        ground,
        depth_m,
        points,
        normals,
        segmentation,
        objects,
        columns,
        contacts,
        timings: laps.timings,
    }
}

/// Analyses `frames` (z16, all of one still scene, described by `header`; one frame or
/// several to fuse), with `rays` the table of the header's intrinsics.
pub fn analyze(
    frames: &[&[u16]],
    header: &FrameHeader,
    rays: &RayTable,
    params: &PerceptionParams,
) -> Result<Analysis, PerceptionError> {
    let mut laps = Laps::start();
    let params = &params.for_frames(frames.len());
    let cloud = cloud(frames, header, rays, params, None, &mut laps)?;
    let (inside, cropped) = crop(&cloud.points, &params.workspace);
    laps.lap("crop");
    let view = &cloud.view;
    let ground = plane::fit(
        &cropped,
        view.eye,
        Some([0.0, 0.0, 1.0]),
        view.fx,
        &params.noise,
        &params.plane,
    )?
    .plane;
    laps.lap("plane");
    let seg = &params.segment;
    let (depth_m, points) = (&cloud.depth_m, &cloud.points);
    let object = segment::candidates(depth_m, points, &ground, &inside, view, seg);
    let normals = segment::normals(points, depth_m, &object, view, seg);
    laps.lap("normals");
    let segmentation = segment::segment(depth_m, points, &normals, &object, &inside, view, seg);
    laps.lap("segment");
    Ok(finish(cloud, ground, normals, segmentation, params, laps))
}
