//! PCL's supervoxels + LCCP, the seed paper's segmentation, run on the cloud stiction's own
//! segmentation sees, for the perception bench and `stiction-eval lccp`.
//!
//! The command is built from `tests/lccp` (`tests/lccp/build`, which needs cmake and
//! Debian's `libpcl-dev`); it is found at `$STICTION_LCCP` or at `target/lccp/lccp`. The
//! cloud is the analysis's object candidates: every pixel with a point inside the workspace
//! that the analysis did not call ground (the smoothed depth's points, world frame, as
//! segmentation reads them). Its labels go back to those pixels; the rest stay ground or
//! none, as the analysis has them, so both segmentations are scored on the same footing.

use std::path::{Path, PathBuf};
use std::process::Command;

use stiction_service::perception::segment::{GROUND, NONE, is_object};
use stiction_service::perception::{Analysis, Workspace};

/// The pixels of `analysis` LCCP is given: those with a point inside `workspace` that the
/// analysis did not call ground.
pub fn candidates(analysis: &Analysis, workspace: &Workspace) -> Vec<usize> {
    let labels = &analysis.segmentation.labels;
    (0..labels.len())
        .filter(|&i| {
            let p = analysis.points[i];
            labels[i] != GROUND && !p[0].is_nan() && workspace.contains(p)
        })
        .collect()
}

/// The LCCP command.
#[derive(Debug, Clone)]
pub struct Lccp {
    tool: PathBuf,
    /// PCL's example's parameters unless set: voxel and seed resolution (m), concavity
    /// tolerance (°), smoothness threshold, the least segment (supervoxels), and the sanity
    /// criterion (1: on).
    pub params: Option<[f64; 6]>,
}

/// One run's outcome.
#[derive(Debug, Clone)]
pub struct Segmented {
    /// A label per pixel: [`GROUND`] and [`NONE`] as the analysis has them, LCCP's segment
    /// (from 1) on the candidates, [`NONE`] where LCCP left a point unlabelled.
    pub labels: Vec<u32>,
    /// Points given, supervoxels found, segments made.
    pub points: usize,
    pub supervoxels: usize,
    pub segments: usize,
    /// The two stages' times, reading and writing excluded, ms.
    pub supervoxels_ms: f64,
    pub lccp_ms: f64,
}

impl Segmented {
    /// The labels with every segment that shows less than `min_area_m2` of surface made
    /// [`NONE`] (each pixel at depth z shows (z/fx)², `depth_m` the analysis's depth): the
    /// rule by which stiction drops its own fragments, given to LCCP's.
    pub fn without_fragments(&self, depth_m: &[f32], fx: f64, min_area_m2: f64) -> Vec<u32> {
        let mut area = std::collections::HashMap::<u32, f64>::new();
        for (&l, &z) in self.labels.iter().zip(depth_m) {
            if is_object(l) && z.is_finite() {
                *area.entry(l).or_default() += (z as f64 / fx).powi(2);
            }
        }
        self.labels
            .iter()
            .map(|&l| match area.get(&l) {
                Some(&a) if a < min_area_m2 => NONE,
                _ => l,
            })
            .collect()
    }

    /// Both stages, ms.
    pub fn total_ms(&self) -> f64 {
        self.supervoxels_ms + self.lccp_ms
    }
}

impl Lccp {
    /// The command at `$STICTION_LCCP`, or this workspace's `target/lccp/lccp`; `None` when
    /// it is not there (not built).
    pub fn find() -> Option<Self> {
        let tool = std::env::var_os("STICTION_LCCP")
            .map(PathBuf::from)
            .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/lccp/lccp"));
        tool.is_file().then_some(Self { tool, params: None })
    }

    /// Segments the object candidates of `analysis` (of the frame the workspace crops).
    pub fn segment(&self, analysis: &Analysis, workspace: &Workspace) -> Result<Segmented, String> {
        let labels = &analysis.segmentation.labels;
        let candidates = candidates(analysis, workspace);
        if candidates.is_empty() {
            return Err("the analysis has no object candidates".into());
        }
        let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
        let (cloud, out) = (dir.path().join("cloud.bin"), dir.path().join("labels.bin"));
        let mut bytes = Vec::with_capacity(4 + 12 * candidates.len());
        bytes.extend((candidates.len() as u32).to_le_bytes());
        for &i in &candidates {
            for c in analysis.points[i] {
                bytes.extend(c.to_le_bytes());
            }
        }
        std::fs::write(&cloud, bytes).map_err(|e| format!("{}: {e}", cloud.display()))?;
        let mut command = Command::new(&self.tool);
        command.arg(&cloud).arg(&out);
        if let Some(p) = self.params {
            command.args(p.map(|v| v.to_string()));
        }
        let run = command
            .output()
            .map_err(|e| format!("cannot run {}: {e}", self.tool.display()))?;
        if !run.status.success() {
            return Err(format!(
                "{} failed ({}): {}",
                self.tool.display(),
                run.status,
                String::from_utf8_lossy(&run.stderr).trim()
            ));
        }
        let report = String::from_utf8_lossy(&run.stdout);
        let field = |name: &str| -> Result<f64, String> {
            let mut words = report.split_whitespace();
            words
                .position(|w| w == name)
                .and_then(|_| words.next())
                .and_then(|v| v.parse().ok())
                .ok_or_else(|| format!("no {name} in the report {report:?}"))
        };
        let raw = std::fs::read(&out).map_err(|e| format!("{}: {e}", out.display()))?;
        if raw.len() != 4 * candidates.len() {
            return Err(format!(
                "{} labels for {} points",
                raw.len() / 4,
                candidates.len()
            ));
        }
        let mut segmented = labels
            .iter()
            .map(|&l| if l == GROUND { GROUND } else { NONE })
            .collect::<Vec<_>>();
        for (&i, b) in candidates.iter().zip(raw.chunks_exact(4)) {
            let l = u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
            // LCCP's segments count from 1 (0: unlabelled), GROUND is 0 and NONE u32::MAX.
            segmented[i] = if l == 0 || l == NONE { NONE } else { l };
        }
        Ok(Segmented {
            labels: segmented,
            points: field("points")? as usize,
            supervoxels: field("supervoxels")? as usize,
            segments: field("segments")? as usize,
            supervoxels_ms: field("supervoxels_ms")?,
            lccp_ms: field("lccp_ms")?,
        })
    }
}
