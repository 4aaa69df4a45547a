//! The pile model the daemon answers from: immutable snapshots, built on a worker thread
//! from the frames the daemon accepts, swapped in whole, so that a query never waits for
//! perception.
//!
//! The worker takes a frame whenever it is idle (the newest; the camera never waits). A
//! frame of the model's camera and pose that shows no changed region
//! ([`crate::change`]) confirms the model. A frame that shows a change is modelled at once
//! (after `quick_frames` such frames, 1 by default): perception and mechanics on it
//! ([`crate::perception::analyze`], [`crate::pile`]), so that an extraction shows in the
//! next model. The frames that then confirm that quick model are gathered, and once
//! `fuse_frames` of them have come the scene is modelled again from all of them fused (less
//! noise). A change while refining starts over with a quick model. Each new
//! object is given the id of the previous snapshot's object it overlaps in 3-D, or whose
//! centre of mass is near ([`crate::identity`]), each old id at most once; every other
//! object gets a new id, and an id is never reused. A frame from another camera pose is
//! modelled in the world frame like any other and associated the same way, so ids survive
//! a camera move. An object whose mechanical
//! neighbourhood is as it was keeps its previous assessment ([`crate::reuse`]): after one
//! object is taken out, only its neighbours and what it stood on are solved again.
//!
//! Every new snapshot is announced: a [`ModelSummary`] on the `model_updated` service and
//! its event, from the worker's own iceoryx2 node. The registry of ids and the extraction
//! journal are kept in [`crate::store`]. Each model is built with the density and friction
//! scales measured extractions have refined ([`crate::refine`]); a frame that shows nothing
//! changed still rebuilds the model when they have changed since.
//!
//! A frame that shows objects of the model taken out and nothing else ([`crate::removal`])
//! is modelled without perception: the model's objects minus those, with the mechanics of
//! the objects whose neighbourhood changed solved again; the frames that follow refine it
//! as they refine any quick model. Any other change of the model's view perceives again
//! only the region that changed ([`region_to_perceive`], [`crate::perception::region`]):
//! the rest of the model keeps its depth, normals and segments, so its objects keep their
//! description and, through [`crate::reuse`], their assessments. The frames that refine such
//! a model (or one edited by a removal) perceive that region again from `fuse_frames`
//! frames; a change elsewhere in between adds its region to it.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, RwLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use serde::Deserialize;
use stiction_shared::query::{BestReport, ContactReport, EffortReport, ObjectReport};
use stiction_shared::services::{self, Access};
use stiction_shared::{FrameHeader, ModelSummary, PROTOCOL_VERSION, ServiceNames};
use tracing::{debug, warn};

use crate::change::{self, Change, ChangeParams, Depths, RegionParams, compare};
use crate::identity;
pub use crate::identity::{IdentityParams, Known};
use crate::mechanics::{self, Assessment, Limits, MechanicsParams};
use crate::perception::contacts::{self, ObjectContact, With};
use crate::perception::deproject::RayTable;
use crate::perception::objects::Object;
use crate::perception::plane::Plane;
use crate::perception::region::{self, Prior};
use crate::perception::segment;
use crate::perception::world::Transform;
use crate::perception::{self, Analysis, NoiseModel, PerceptionParams};
use crate::pile::{self, PileMechanics};
use crate::refine::{RefineParams, Scales};
use crate::removal::{self, RemovalParams};
use crate::reuse::{self, BodyState, ReuseParams};
use crate::store::{Registered, Store};

/// `[model]`: how the daemon builds its model.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelParams {
    /// Consecutive frames fused into one model (1..=32).
    pub fuse_frames: usize,
    /// A frame that shows a change is modelled as soon as this many frames show it
    /// (1..=fuse_frames), so that an extraction is seen at once; frames of the same scene
    /// then refine it into a model of `fuse_frames` fused frames.
    pub quick_frames: usize,
    /// When a frame counts as showing a changed pile.
    pub change: ChangeParams,
    /// When an object keeps its previous assessment.
    pub reuse: ReuseParams,
    /// When a new object is an object known before.
    pub identity: IdentityParams,
    /// How measured extractions refine the priors.
    pub refine: RefineParams,
    /// When a change is an object taken out, modelled without perception.
    pub removal: RemovalParams,
    /// When a change is modelled by perceiving its region again.
    pub region: RegionParams,
}

impl Default for ModelParams {
    fn default() -> Self {
        Self {
            fuse_frames: 5,
            quick_frames: 1,
            change: ChangeParams::default(),
            reuse: ReuseParams::default(),
            identity: IdentityParams::default(),
            refine: RefineParams::default(),
            removal: RemovalParams::default(),
            region: RegionParams::default(),
        }
    }
}

impl ModelParams {
    /// Checks the numbers: the error names the key.
    pub fn check(&self) -> Result<(), (String, String)> {
        if !(1..=32).contains(&self.fuse_frames) {
            return Err((
                "fuse_frames".into(),
                format!("must be between 1 and 32, got {}", self.fuse_frames),
            ));
        }
        if !(1..=self.fuse_frames).contains(&self.quick_frames) {
            return Err((
                "quick_frames".into(),
                format!(
                    "must be between 1 and fuse_frames ({}), got {}",
                    self.fuse_frames, self.quick_frames
                ),
            ));
        }
        self.change
            .check()
            .map_err(|(key, reason)| (format!("change.{key}"), reason))?;
        self.reuse
            .check()
            .map_err(|(key, reason)| (format!("reuse.{key}"), reason))?;
        self.identity
            .check()
            .map_err(|(key, reason)| (format!("identity.{key}"), reason))?;
        self.refine
            .check()
            .map_err(|(key, reason)| (format!("refine.{key}"), reason))?;
        self.removal
            .check()
            .map_err(|(key, reason)| (format!("removal.{key}"), reason))?;
        self.region
            .check()
            .map_err(|(key, reason)| (format!("region.{key}"), reason))
    }
}

/// One frame, copied out of shared memory for the worker.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Its header.
    pub header: FrameHeader,
    /// Its depth, row-major.
    pub depth: Vec<u16>,
}

/// One model: what every answer is computed from.
#[derive(Debug)]
pub struct Snapshot {
    /// Its version: 1, 2, … in the order built.
    pub version: u64,
    /// The sequence of the newest frame it was built from.
    pub frame_sequence: u64,
    /// When it was built.
    pub built: Instant,
    /// Its objects, with their manifolds.
    pub objects: Vec<ObjectReport>,
    /// Each object's assessment (for answers under other limits).
    assessments: Vec<Option<Assessment>>,
    /// What the next model compares to take assessments over ([`crate::reuse`]), per
    /// object.
    states: Vec<BodyState>,
    /// The mechanics model of the whole pile: body k is object k.
    pile: mechanics::Model,
    /// The prior scales it was built with.
    pub scales: Scales,
    /// Time to build it: perception and mechanics.
    pub build_time: Duration,
    /// Frames fused into it.
    pub frames: usize,
    /// The header of the newest frame it was built from.
    pub header: FrameHeader,
    /// The depth it was built from (fused and smoothed, camera frame, m; NaN = none), for
    /// change detection.
    pub depth_m: Vec<f32>,
    /// What it was built from, for a model that only takes an object out of it
    /// ([`crate::removal`]).
    pub perceived: Perceived,
    /// Objects known before it that it segmented together with another: their ids are
    /// not its objects', but the next model may give them back ([`identity::absorbed`]).
    absorbed: Vec<Known>,
}

impl Snapshot {
    /// The snapshot of `built` from `perceived`, from `frames` frames up to `header`'s,
    /// whose fused and smoothed depth was `depth_m`.
    pub fn new(
        version: u64,
        header: FrameHeader,
        frames: usize,
        depth_m: Vec<f32>,
        perceived: Perceived,
        built: Built,
        build_time: Duration,
    ) -> Self {
        Self {
            version,
            frame_sequence: header.sequence,
            built: Instant::now(),
            objects: built.objects,
            assessments: built.assessments,
            states: built.states,
            pile: built.pile,
            scales: built.scales,
            frames,
            build_time,
            header,
            depth_m,
            perceived,
            absorbed: built.absorbed,
        }
    }

    /// The mechanics model of the whole pile, and the index of object `id`'s body in it.
    pub fn body_of(&self, id: u64) -> Option<(&mechanics::Model, usize)> {
        let k = self.objects.iter().position(|o| o.id == id)?;
        (k < self.pile.bodies.len()).then_some((&self.pile, k))
    }

    /// The known objects a model after this one gives ids from: its own, and those it
    /// segmented together with another.
    pub fn known(&self) -> Vec<Known> {
        // Object k is the report of perceived object k.
        self.objects
            .iter()
            .enumerate()
            .map(|(k, o)| Known {
                id: o.id,
                centre_of_mass: o.centre_of_mass,
                extent: o.extent,
                major_axis: Some([o.major_axis[0], o.major_axis[1]]),
                footprint: self
                    .perceived
                    .objects
                    .get(k)
                    .map(|p| p.footprint.clone())
                    .unwrap_or_default(),
            })
            .chain(self.absorbed.iter().cloned())
            .collect()
    }

    /// The best extraction under `limits`: the first of [`mechanics::rank`] if it is
    /// feasible (objects of a pile that cannot stand as perceived never are).
    pub fn best(&self, limits: &Limits) -> Option<BestReport> {
        let assessed = || {
            self.assessments
                .iter()
                .enumerate()
                .filter_map(|(k, a)| a.as_ref().map(|a| (k, a)))
        };
        let k = *mechanics::rank(assessed(), limits).first()?;
        let a = self.assessments[k]
            .as_ref()
            .filter(|a| a.feasible(limits))?;
        let high = a.newtons[2]?;
        Some(BestReport {
            object: self.objects[k].id,
            direction: a.direction,
            newtons: a.newtons[1]?,
            max_newtons: high,
            torque_nm: a.torque_nm,
            limits: [limits.max_force_n, limits.max_torque_nm],
            force_margin_n: limits.max_force_n - high,
            candidates: assessed().count() as u32,
        })
    }

    /// One object, with its manifold.
    pub fn object(&self, id: u64) -> Option<ObjectReport> {
        self.objects.iter().find(|o| o.id == id).cloned()
    }

    /// Every object, without manifolds.
    pub fn objects(&self) -> Vec<ObjectReport> {
        self.objects
            .iter()
            .map(|o| ObjectReport {
                manifold: Vec::new(),
                ..o.clone()
            })
            .collect()
    }
}

/// Builds the reports of `perceived`'s objects, with ids from `id_of` (by label).
fn reports(
    perceived: &Perceived,
    mass_factors: [f64; 3],
    mechanics: &PileMechanics,
    limits: &Limits,
    id_of: &dyn Fn(u32) -> u64,
    assessed_in: &[u64],
) -> Vec<ObjectReport> {
    perceived
        .objects
        .iter()
        .enumerate()
        .map(|(k, o)| {
            let contacts = contacts::seen_from(&perceived.contacts, o.label)
                .map(|seen| ContactReport {
                    with: match seen.with {
                        With::Ground => None,
                        With::Object(l) => Some(id_of(l)),
                    },
                    kind: seen.kind().name().to_string(),
                    normal: seen.normal,
                    points: seen.points,
                })
                .collect();
            let (effort, effort_error, feasible, manifold) = match &mechanics.assessments[k] {
                Ok(a) => (
                    Some(EffortReport {
                        model: a.model.name().to_string(),
                        newtons: a.newtons,
                        direction: a.direction,
                        torque_nm: a.torque_nm,
                        relaxed: a.relaxed,
                        partly_seen: a.partly_seen,
                        held: a.held.iter().map(|&i| id_of(mechanics.labels[i])).collect(),
                        marginal: a.marginal,
                        assessed_in: assessed_in[k],
                    }),
                    None,
                    a.feasible(limits),
                    a.manifold
                        .samples
                        .iter()
                        .map(|s| (s.direction, s.newtons))
                        .collect(),
                ),
                Err(e) => (None, Some(e.to_string()), false, Vec::new()),
            };
            let [cx, cy] = o.box_axes[0];
            ObjectReport {
                id: id_of(o.label),
                shape: o.shape.name().to_string(),
                centre_of_mass: o.centre_of_mass,
                extent: o.box_size,
                major_axis: [cx, cy, 0.0],
                volume_m3: o.volume_m3,
                mass_kg: [0, 1, 2].map(|k| o.mass_kg[k] * mass_factors[k]),
                hidden: o.hidden,
                seen_m2: o.seen_m2,
                effort,
                effort_error,
                feasible,
                contacts,
                manifold,
            }
        })
        .collect()
}

/// What a new model is built against.
#[derive(Debug, Clone, Copy)]
pub struct Next<'a> {
    /// Its version.
    pub version: u64,
    /// The first id a new object may take.
    pub first_new_id: u64,
    /// The objects known before it, whose ids its objects may take.
    pub known: &'a [Known],
    /// The model before it, whose assessments it may take over (only if it was built with
    /// the same scales).
    pub previous: Option<&'a Snapshot>,
    /// The scales on the density prior and the friction coefficient ([`crate::refine`]).
    pub scales: Scales,
}

impl Next<'_> {
    /// The first model: version 1, ids from 1, nothing known before it, the prior's
    /// scales.
    pub fn first() -> Self {
        Next {
            version: 1,
            first_new_id: 1,
            known: &[],
            previous: None,
            scales: Scales::default(),
        }
    }
}

/// A model's objects, from [`build`].
#[derive(Debug)]
pub struct Built {
    /// The objects, with their manifolds.
    pub objects: Vec<ObjectReport>,
    /// Each object's assessment.
    pub assessments: Vec<Option<Assessment>>,
    /// Each object's state for the next model's reuse test.
    pub states: Vec<BodyState>,
    /// The mechanics model of the whole pile: body k is object k.
    pub pile: mechanics::Model,
    /// The scales it was built with.
    pub scales: Scales,
    /// How many assessments were taken over from the previous model.
    pub reused: usize,
    /// The first id the next new object may take.
    pub next_id: u64,
    /// Known objects segmented together with another ([`identity::absorbed`]).
    pub absorbed: Vec<Known>,
    /// Time spent on mechanics.
    pub mechanics_time: Duration,
}

/// What a model is built from: perception's objects and their contacts, the labels of the
/// pixels they were found in, and what perceiving a region of it again needs.
#[derive(Debug, Clone, Default)]
pub struct Perceived {
    /// The objects.
    pub objects: Vec<Object>,
    /// Their contacts, each touching pair once.
    pub contacts: Vec<ObjectContact>,
    /// Per pixel of the frame, the object seen there (its label) or
    /// [`crate::perception::segment::NONE`] / [`crate::perception::segment::GROUND`].
    pub labels: Vec<u32>,
    /// Per pixel, the surface normal (world frame; NaN off the objects). Shared: a model
    /// without a removed object keeps them (4.9 MB at 848×480, copied in 1 ms).
    pub normals: Arc<[[f32; 3]]>,
    /// The pose and the support plane they were found with (none for a model built
    /// otherwise, as in tests).
    pub scene: Option<(Transform, Plane)>,
    /// The pixels perceived from fewer frames than the rest since the model was last
    /// perceived whole from `fuse_frames` frames: a region perceived again, or a removal.
    /// The frames that refine the model perceive these again. None when the whole model
    /// was perceived from the same frames.
    pub unrefined: Option<Vec<bool>>,
}

impl Perceived {
    /// What `analysis` found.
    pub fn of(analysis: &Analysis) -> Self {
        Self::from(analysis.clone())
    }

    /// The model's part that perceiving a region again keeps, with its `depth_m`; none
    /// without a pose and plane.
    pub fn prior<'a>(&'a self, depth_m: &'a [f32]) -> Option<Prior<'a>> {
        let (world_from_camera, ground) = self.scene?;
        Some(Prior {
            world_from_camera,
            ground,
            depth_m,
            normals: &self.normals,
            labels: &self.labels,
        })
    }

    /// The same without the objects `gone` (labels) and their contacts, their pixels
    /// unlabelled.
    pub fn without(&self, gone: &[u32]) -> Self {
        let kept = |l: u32| !gone.contains(&l);
        Self {
            objects: self
                .objects
                .iter()
                .filter(|o| kept(o.label))
                .cloned()
                .collect(),
            contacts: self
                .contacts
                .iter()
                .filter(|c| kept(c.object) && !matches!(c.with, With::Object(m) if !kept(m)))
                .cloned()
                .collect(),
            labels: match gone {
                // One object taken out (the usual case): a select that vectorises.
                &[g] => (self.labels.iter())
                    .map(|&l| if l == g { segment::NONE } else { l })
                    .collect(),
                _ => (self.labels.iter())
                    .map(|&l| if gone.contains(&l) { segment::NONE } else { l })
                    .collect(),
            },
            normals: self.normals.clone(),
            scene: self.scene,
            unrefined: self.unrefined.clone(),
        }
    }
}

impl From<Analysis> for Perceived {
    fn from(a: Analysis) -> Self {
        Self {
            objects: a.objects,
            contacts: a.contacts,
            labels: a.segmentation.labels,
            normals: a.normals.into(),
            scene: Some((a.world_from_camera, a.ground)),
            unrefined: None,
        }
    }
}

/// Gives the objects of `perceived` their ids (from `next.known`, else new), and assesses
/// each with `mechanics`, taking over the previous model's assessment where `reuse`
/// allows.
pub fn build(
    perceived: &Perceived,
    next: &Next,
    mechanics: &MechanicsParams,
    params: &ModelParams,
) -> Built {
    let mut next_id = next.first_new_id;
    let ids = identity::associate(
        &perceived.objects,
        next.known,
        &mut next_id,
        &params.identity,
    );
    let absorbed = identity::absorbed(&perceived.objects, next.known, &ids, &params.identity);
    let id_of = |l: u32| ids.iter().find(|&&(x, _)| x == l).map_or(0, |&(_, id)| id);
    let scales = next.scales;
    let mechanics = &MechanicsParams {
        friction: mechanics.friction * scales.friction,
        ..*mechanics
    };
    let (mut pile_model, mut masses, labels) =
        pile::model_of(&perceived.objects, &perceived.contacts, mechanics.friction);
    for b in &mut pile_model.bodies {
        b.mass_kg *= scales.density;
    }
    let factors = scales.mass_factors();
    for (m, f) in [&mut masses.low, &mut masses.expected, &mut masses.high]
        .into_iter()
        .zip(factors)
    {
        m.iter_mut().for_each(|v| *v *= f);
    }
    let body_ids: Vec<u64> = labels.iter().map(|&l| id_of(l)).collect();
    let states = reuse::states(&pile_model, &body_ids);
    // An object whose neighbourhood is as it was keeps its assessment (and the version it
    // was made in).
    let carried: Vec<Option<(Assessment, u64)>> = (0..body_ids.len())
        .map(|t| {
            let p = next.previous.filter(|p| p.scales == scales)?;
            if mechanics.model != mechanics::ModelKind::Pile
                || !reuse::unchanged(
                    &pile_model,
                    &states,
                    &p.states,
                    t,
                    mechanics.hops,
                    &params.reuse,
                )
            {
                return None;
            }
            let k = p.objects.iter().position(|o| o.id == body_ids[t])?;
            let mut a = p.assessments[k].clone()?;
            // Its bodies by their index in this model (body k is object k in both).
            let now = |j: usize| {
                let id = p.objects.get(j)?.id;
                body_ids.iter().position(|&b| b == id)
            };
            a.target = t;
            a.unbalanced = a.unbalanced.and_then(now);
            a.held = a.held.iter().filter_map(|&j| now(j)).collect();
            Some((a, p.objects[k].effort.as_ref()?.assessed_in))
        })
        .collect();
    let whole = pile_model.clone();
    let assessed = pile::assess_model_reusing(
        pile_model,
        &masses,
        labels,
        &pile::Seen::of(&perceived.objects),
        mechanics,
        &mechanics.limits,
        &[],
        &|t| carried[t].as_ref().map(|c| c.0.clone()),
    );
    let assessed_in: Vec<u64> = carried
        .iter()
        .map(|c| c.as_ref().map_or(next.version, |c| c.1))
        .collect();
    let objects = reports(
        perceived,
        factors,
        &assessed,
        &mechanics.limits,
        &id_of,
        &assessed_in,
    );
    Built {
        objects,
        pile: whole,
        scales,
        reused: assessed.reused.iter().filter(|&&r| r).count(),
        assessments: assessed.assessments.into_iter().map(Result::ok).collect(),
        states,
        next_id,
        absorbed,
        mechanics_time: assessed.elapsed,
    }
}

/// How long the daemon waits at start for the model worker to open its announcements.
pub const ANNOUNCER_TIMEOUT: Duration = Duration::from_secs(5);

/// The model worker's nice value: below the frame and query thread's, so that a rebuild
/// never delays a frame's intake or an answer.
pub const WORKER_NICENESS: i32 = 10;

#[derive(Default)]
struct Shared {
    /// The frame waiting for the worker.
    slot: Mutex<Option<Frame>>,
    wake: Condvar,
    stop: AtomicBool,
    current: RwLock<Option<Arc<Snapshot>>>,
    /// Frame sets perception or mechanics could not model.
    failures: AtomicU64,
    /// The last such failure, for status and logs.
    last_failure: Mutex<Option<String>>,
    /// Frames taken from the slot.
    taken: AtomicU64,
    /// Frames that showed the pile unchanged (the model stands).
    unchanged: AtomicU64,
    /// Models built without perception: a removal and nothing else.
    removals_modelled: AtomicU64,
    /// Models built by perceiving a changed region only.
    regions_modelled: AtomicU64,
    /// Objects reported taken out: their ids are never given again.
    extracted: Mutex<Vec<u64>>,
    /// The prior scales the next model is built with.
    scales: Mutex<Scales>,
}

/// The worker that builds snapshots, and the latest one.
pub struct Modeller {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for Modeller {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Modeller")
            .field("version", &self.snapshot().map(|s| s.version))
            .finish_non_exhaustive()
    }
}

impl Modeller {
    /// Starts the worker.
    /// With `announce` (the daemon's service names and iceoryx2 config), it publishes a
    /// [`ModelSummary`] on every new snapshot.
    pub fn spawn(
        perception: PerceptionParams,
        mechanics: MechanicsParams,
        model: ModelParams,
        announce: Option<(ServiceNames, Option<PathBuf>)>,
        store: Option<Arc<Mutex<Store>>>,
    ) -> Self {
        let shared = Arc::new(Shared::default());
        // What the store remembers: the ids given, and those taken out.
        let (registry, next_id) = match &store {
            Some(s) => match s.lock() {
                Ok(s) => (
                    s.registry().unwrap_or_else(|e| {
                        warn!("cannot read the object registry: {e}");
                        Vec::new()
                    }),
                    s.next_id().unwrap_or(1),
                ),
                Err(_) => (Vec::new(), 1),
            },
            None => (Vec::new(), 1),
        };
        if let Ok(mut e) = shared.extracted.lock() {
            e.extend(registry.iter().filter(|r| r.extracted).map(|r| r.id));
        }
        let worker = Arc::clone(&shared);
        // The worker opens the announcement service itself (its iceoryx2 ports stay on its
        // thread); the daemon is not ready until it has, so that a watcher connecting once
        // the daemon is ready finds it.
        let (opened, announcing) = std::sync::mpsc::sync_channel::<()>(1);
        let thread = std::thread::Builder::new()
            .name("stiction-model".into())
            .spawn(move || {
                // Frames and queries come first: the model waits for a free core.
                if let Err(e) = rustix::process::setpriority_process(
                    Some(rustix::thread::gettid()),
                    WORKER_NICENESS,
                ) {
                    debug!("the model worker keeps its priority: {e}");
                }
                let announcer = announce.and_then(|(names, config)| {
                    Announcer::open(&names, config.as_deref())
                        .map_err(|e| warn!("model changes will not be announced: {e}"))
                        .ok()
                });
                let _ = opened.send(());
                let memory = Memory {
                    registry,
                    next_id,
                    store,
                };
                work(
                    &worker,
                    &perception,
                    &mechanics,
                    &model,
                    announcer.as_ref(),
                    memory,
                )
            })
            .expect("a thread can be spawned");
        if announcing.recv_timeout(ANNOUNCER_TIMEOUT).is_err() {
            warn!(
                "the model worker did not open its announcements within {} s",
                ANNOUNCER_TIMEOUT.as_secs()
            );
        }
        Self {
            shared,
            thread: Some(thread),
        }
    }

    /// Whether the worker would take a frame now (it is idle and has none waiting).
    pub fn wants_frame(&self) -> bool {
        self.shared
            .slot
            .lock()
            .map(|s| s.is_none())
            .unwrap_or(false)
    }

    /// Hands the worker a frame (replacing one it has not taken yet).
    pub fn offer(&self, frame: Frame) {
        if let Ok(mut slot) = self.shared.slot.lock() {
            *slot = Some(frame);
            self.shared.wake.notify_one();
        }
    }

    /// The latest snapshot.
    pub fn snapshot(&self) -> Option<Arc<Snapshot>> {
        self.shared.current.read().ok()?.clone()
    }

    /// Notes that object `id` was taken out: no later model gives its id to anything.
    pub fn extracted(&self, id: u64) {
        if let Ok(mut e) = self.shared.extracted.lock() {
            e.push(id);
        }
    }

    /// The prior scales the next model is built with.
    pub fn scales(&self) -> Scales {
        self.shared.scales.lock().map(|s| *s).unwrap_or_default()
    }

    /// Sets the prior scales the next model is built with.
    pub fn set_scales(&self, scales: Scales) {
        if let Ok(mut s) = self.shared.scales.lock() {
            *s = scales;
        }
    }

    /// Frames the worker took (the others were offered while it was busy).
    pub fn taken(&self) -> u64 {
        self.shared.taken.load(Ordering::Relaxed)
    }

    /// Frames taken that showed the pile unchanged.
    pub fn unchanged(&self) -> u64 {
        self.shared.unchanged.load(Ordering::Relaxed)
    }

    /// Models built without perception, from frames that showed objects taken out and
    /// nothing else.
    pub fn removals_modelled(&self) -> u64 {
        self.shared.removals_modelled.load(Ordering::Relaxed)
    }

    /// Models built by perceiving a changed region only ([`region_to_perceive`]).
    pub fn regions_modelled(&self) -> u64 {
        self.shared.regions_modelled.load(Ordering::Relaxed)
    }

    /// Frame sets that could not be modelled, and the last reason.
    pub fn failures(&self) -> (u64, Option<String>) {
        (
            self.shared.failures.load(Ordering::Relaxed),
            self.shared.last_failure.lock().ok().and_then(|f| f.clone()),
        )
    }
}

impl Drop for Modeller {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        self.shared.wake.notify_all();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The worker's own ports (iceoryx2 ports stay on the thread that made them).
struct Announcer {
    publisher: Publisher<ipc::Service, ModelSummary, ()>,
    notifier: Notifier<ipc::Service>,
    /// Wakes the daemon's own loop (it answers the clients waiting for a new model).
    daemon: Notifier<ipc::Service>,
    _node: Node<ipc::Service>,
}

impl Announcer {
    fn open(names: &ServiceNames, config: Option<&std::path::Path>) -> anyhow::Result<Self> {
        let node = services::create_node("stictiond-model", config, false)?;
        let retry = Duration::from_millis(100);
        let publisher = services::with_retries(
            || services::model_updates(&node, names, Access::OpenOrCreate),
            10,
            retry,
        )?
        .publisher_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("cannot publish {}: {e:?}", names.model_updated()))?;
        let notifier_of = |service: String| -> anyhow::Result<Notifier<ipc::Service>> {
            services::with_retries(
                || services::event(&node, &service, Access::OpenOrCreate),
                10,
                retry,
            )?
            .notifier_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("cannot notify {service}: {e:?}"))
        };
        let notifier = notifier_of(names.model_updated())?;
        let daemon = notifier_of(names.query())?;
        Ok(Self {
            publisher,
            notifier,
            daemon,
            _node: node,
        })
    }

    fn announce(&self, snapshot: &Snapshot, limits: &Limits) {
        let best = snapshot.best(limits);
        let summary = ModelSummary {
            protocol_version: PROTOCOL_VERSION,
            objects: snapshot.objects.len() as u32,
            model_version: snapshot.version,
            frame_sequence: snapshot.frame_sequence,
            best_object: best.as_ref().map_or(0, |b| b.object),
            best_newtons: best.as_ref().map_or(f64::NAN, |b| b.newtons),
        };
        if let Err(e) = self.publisher.send_copy(summary) {
            warn!("cannot announce model {}: {e:?}", snapshot.version);
        } else if let Err(e) = self.notifier.notify() {
            warn!("cannot wake model watchers: {e:?}");
        }
        if let Err(e) = self.daemon.notify() {
            warn!("cannot wake the daemon for its waiting clients: {e:?}");
        }
    }
}

/// What the worker remembers across restarts.
struct Memory {
    /// The registry as it was at start: the first model's objects take these ids.
    registry: Vec<Registered>,
    /// The next id to give.
    next_id: u64,
    /// Where every model is recorded.
    store: Option<Arc<Mutex<Store>>>,
}

fn work(
    shared: &Shared,
    perception: &PerceptionParams,
    mechanics: &MechanicsParams,
    model: &ModelParams,
    announcer: Option<&Announcer>,
    memory: Memory,
) {
    let mut window: Vec<Frame> = Vec::new();
    // Whether `window` gathers frames of the current model's scene to refine it (else
    // frames that showed a change).
    let mut refining = false;
    // The change the last frame of `window` showed against the current model (none when
    // it was of another view, or there was no model).
    let mut window_change: Option<Change> = None;
    let mut rays: Option<RayTable> = None;
    let mut version = 0u64;
    let Memory {
        registry,
        mut next_id,
        store,
    } = memory;
    loop {
        // The next frame; when frames stop coming with some gathered, model those.
        let frame = {
            let Ok(mut slot) = shared.slot.lock() else {
                return;
            };
            loop {
                if shared.stop.load(Ordering::Relaxed) {
                    return;
                }
                if let Some(f) = slot.take() {
                    shared.taken.fetch_add(1, Ordering::Relaxed);
                    break Some(f);
                }
                let (s, timeout) = match shared.wake.wait_timeout(slot, QUIET) {
                    Ok(r) => r,
                    Err(_) => return,
                };
                slot = s;
                if timeout.timed_out() && !window.is_empty() && slot.is_none() {
                    break None;
                }
            }
        };
        if let Some(frame) = frame {
            // Whether it shows the current model's scene: same camera and pose, nothing
            // changed beyond the noise, and no prior refined since.
            let current = shared.current.read().ok().and_then(|c| c.clone());
            let change = current
                .as_ref()
                .filter(|c| same_view(&c.header, &frame.header))
                .map(|c| change_of(c, &frame, perception, model));
            let unchanged = current.as_ref().is_some_and(|current| {
                shared.scales.lock().is_ok_and(|s| *s == current.scales)
                    && change.as_ref().is_some_and(Change::none)
            });
            // An object taken out and nothing else: the model without it, at once and
            // without perception; the frames that follow refine it.
            let taken_out = match (&current, &change) {
                (Some(c), Some(change)) if model.removal.enabled && !unchanged => {
                    let d = removal::differences(
                        &depths(c, &frame),
                        &c.perceived.labels,
                        &c.perceived.objects,
                        &perception.noise,
                        &model.change,
                        &model.removal,
                    );
                    d.removal(&model.removal).map(|gone| (c, gone, d, change))
                }
                _ => None,
            };
            if let Some((c, gone, differences, change)) = taken_out {
                let started = Instant::now();
                window.clear();
                refining = false;
                let mut edited = c.perceived.without(&gone);
                if model.region.enabled {
                    // What the frames that refine it perceive again: the change, where the
                    // objects taken out were, and what the model had yet to refine.
                    let mut changed = change::changed_pixels(
                        &depths(c, &frame),
                        &perception.noise,
                        &model.change,
                        change,
                    );
                    for (m, l) in changed.iter_mut().zip(&c.perceived.labels) {
                        *m |= gone.contains(l);
                    }
                    if let Some(before) = &c.perceived.unrefined {
                        changed.iter_mut().zip(before).for_each(|(m, &b)| *m |= b);
                    }
                    edited.unrefined = Some(changed);
                }
                let known = known_now(Some(c), &registry, shared);
                let next = Next {
                    version: version + 1,
                    first_new_id: next_id,
                    known: &known,
                    previous: Some(c),
                    scales: shared.scales.lock().map(|s| *s).unwrap_or_default(),
                };
                match guarded(|| Ok(build(&edited, &next, mechanics, model))) {
                    Ok(built) => {
                        next_id = built.next_id;
                        version += 1;
                        let h = &frame.header;
                        let depth_m =
                            differences.depth_after(&c.depth_m, &frame.depth, h.depth_scale_m);
                        // Counted as a model of one frame, so that the frames that follow
                        // refine it with perception.
                        let snapshot = Snapshot::new(
                            version,
                            frame.header,
                            1,
                            depth_m,
                            edited,
                            built,
                            started.elapsed(),
                        );
                        debug!(
                            "model {version}: objects {gone:?} of the model taken out (frame {}), no \
                             perception, in {:.1} ms",
                            h.sequence,
                            snapshot.build_time.as_secs_f64() * 1e3
                        );
                        shared.removals_modelled.fetch_add(1, Ordering::Relaxed);
                        if !publish(shared, store.as_deref(), announcer, mechanics, snapshot) {
                            return;
                        }
                    }
                    Err(e) => fail(shared, format!("frame {}: {e}", frame.header.sequence)),
                }
                continue;
            }
            if unchanged {
                shared.unchanged.fetch_add(1, Ordering::Relaxed);
                if window.is_empty() {
                    // It confirms the model, and refines one of fewer frames.
                    if current
                        .as_ref()
                        .is_some_and(|c| c.frames >= model.fuse_frames)
                    {
                        continue;
                    }
                    refining = true;
                }
            } else if refining {
                // A change while refining: model the change at once instead.
                window.clear();
                refining = false;
            }
            window_change = change;
            // Frames gathered for a change must show one scene; those refining a model are
            // each of its scene already.
            let scene = (!refining).then_some((&perception.noise, &model.change));
            gather(&mut window, frame, scene);
            let needed = if refining {
                model.fuse_frames
            } else {
                model.quick_frames
            };
            if window.len() < needed {
                continue;
            }
        }
        let refine = refining;
        refining = false;
        let started = Instant::now();
        let header = window.last().expect("a gathered frame").header;
        if !rays
            .as_ref()
            .is_some_and(|r| r.matches(&header.intrinsics, header.width, header.height))
        {
            rays = match RayTable::new(&header.intrinsics, header.width, header.height) {
                Ok(r) => Some(r),
                Err(e) => {
                    fail(shared, format!("frame {}: {e}", header.sequence));
                    window.clear();
                    continue;
                }
            };
        }
        let depth: Vec<&[u16]> = window.iter().map(|f| f.depth.as_slice()).collect();
        let fused = depth.len();
        let rays_now = rays.as_ref().expect("built");
        let previous = shared.current.read().ok().and_then(|c| c.clone());
        let known = known_now(previous.as_deref(), &registry, shared);
        // Only the changed region perceived again, when the model is of the same view.
        let last = window.last().expect("a gathered frame");
        let regional = previous.as_deref().and_then(|p| {
            let since = if refine {
                Since::Refining
            } else {
                Since::Changed(window_change.as_ref()?)
            };
            let region = region_to_perceive(p, last, since, perception, model)?;
            Some((p.perceived.prior(&p.depth_m)?, region))
        });
        let built = guarded(|| {
            let mut a = match &regional {
                Some((prior, region)) => {
                    region::reanalyze(&depth, &header, rays_now, perception, prior, region)
                }
                None => perception::analyze(&depth, &header, rays_now, perception),
            }
            .map_err(|e| e.to_string())?;
            let depth_m = std::mem::take(&mut a.depth_m);
            let mut perceived = Perceived::from(a);
            // A region perceived from fewer frames than the rest is perceived again by the
            // frames that refine the model.
            if fused < model.fuse_frames {
                perceived.unrefined = regional.as_ref().map(|(_, region)| region.clone());
            }
            let next = Next {
                version: version + 1,
                first_new_id: next_id,
                known: &known,
                previous: previous.as_deref(),
                scales: shared.scales.lock().map(|s| *s).unwrap_or_default(),
            };
            let b = build(&perceived, &next, mechanics, model);
            Ok((depth_m, perceived, b))
        });
        window.clear();
        let (depth_m, perceived, built) = match built {
            Ok(b) => b,
            Err(e) => {
                fail(shared, format!("frames up to {}: {e}", header.sequence));
                continue;
            }
        };
        next_id = built.next_id;
        let reused = built.reused;
        version += 1;
        if regional.is_some() {
            shared.regions_modelled.fetch_add(1, Ordering::Relaxed);
        }
        let snapshot = Snapshot::new(
            version,
            header,
            fused,
            depth_m,
            perceived,
            built,
            started.elapsed(),
        );
        debug!(
            "model {version}: {} objects ({reused} assessments taken over) from frames up to {}, \
             {} perceived, in {:.0} ms",
            snapshot.objects.len(),
            header.sequence,
            regional
                .as_ref()
                .map_or("the whole frame".to_string(), |(_, r)| format!(
                    "a region of {:.1} %",
                    100.0 * r.iter().filter(|&&x| x).count() as f64 / r.len().max(1) as f64
                )),
            snapshot.build_time.as_secs_f64() * 1e3
        );
        if !publish(shared, store.as_deref(), announcer, mechanics, snapshot) {
            return;
        }
    }
}

/// `frame` against `model`'s depth.
fn depths<'a>(model: &'a Snapshot, frame: &'a Frame) -> Depths<'a> {
    let h = &frame.header;
    Depths {
        model_m: &model.depth_m,
        frame: &frame.depth,
        depth_scale_m: h.depth_scale_m,
        width: h.width as usize,
        fx: h.intrinsics.fx as f64,
    }
}

/// The tiles of `frame` that changed from `model`'s depth (of the same view).
pub fn change_of(
    model: &Snapshot,
    frame: &Frame,
    perception: &PerceptionParams,
    params: &ModelParams,
) -> Change {
    compare(&depths(model, frame), &perception.noise, &params.change)
}

/// What a model's frames are perceived against ([`region_to_perceive`]).
#[derive(Debug, Clone, Copy)]
pub enum Since<'a> {
    /// They refine the model: what it perceived from fewer frames is perceived again.
    Refining,
    /// They show this change of the model ([`change_of`] of the last of them).
    Changed(&'a Change),
}

/// The region of `previous` to perceive again for a model ending with `last` (its frames
/// of the same view), `since` what: what `previous` perceived from fewer frames, and when
/// they show a change, also what changed. None when the whole frame is to be perceived:
/// regions disabled, another view, no pose and plane kept, a refine of a model perceived
/// whole, or a region over `max_share` of the image.
pub fn region_to_perceive(
    previous: &Snapshot,
    last: &Frame,
    since: Since,
    perception: &PerceptionParams,
    params: &ModelParams,
) -> Option<Vec<bool>> {
    let p = &params.region;
    if !p.enabled
        || !same_view(&previous.header, &last.header)
        || previous.perceived.scene.is_none()
    {
        return None;
    }
    let unrefined = previous.perceived.unrefined.as_ref();
    let changed = match since {
        Since::Refining => unrefined?.clone(),
        Since::Changed(change) => {
            let mut changed = change::changed_pixels(
                &depths(previous, last),
                &perception.noise,
                &params.change,
                change,
            );
            if let Some(u) = unrefined {
                changed.iter_mut().zip(u).for_each(|(c, &u)| *c |= u);
            }
            changed
        }
    };
    let width = last.header.width as usize;
    let region = region::grow(&previous.perceived.labels, &changed, width, p.margin_px);
    let share = region.iter().filter(|&&r| r).count() as f64 / region.len().max(1) as f64;
    (share <= p.max_share).then_some(region)
}

/// The previous model's objects, or at start (no `previous`) the registry's, minus those
/// reported taken out: what a new model's objects take their ids from.
fn known_now(previous: Option<&Snapshot>, registry: &[Registered], shared: &Shared) -> Vec<Known> {
    let taken = shared
        .extracted
        .lock()
        .map(|e| e.clone())
        .unwrap_or_default();
    let known: Vec<Known> = match previous {
        Some(p) => p.known(),
        None => registry
            .iter()
            .map(|r| Known {
                id: r.id,
                centre_of_mass: r.centre_of_mass,
                extent: r.extent,
                major_axis: r.major_axis,
                footprint: Vec::new(),
            })
            .collect(),
    };
    known
        .into_iter()
        .filter(|k| !taken.contains(&k.id))
        .collect()
}

/// Runs `f`, a defect in which (perception or mechanics on some frame) must not stop the
/// model: a panic is caught and named like any frame that cannot be modelled.
fn guarded<T>(f: impl FnOnce() -> Result<T, String>) -> Result<T, String> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|panic| {
        let what = panic
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_default();
        Err(format!("an internal error (please report it): {what}"))
    })
}

/// Records `snapshot` in the store, makes it the current model and announces it. Returns
/// false when the current model's lock is poisoned (the worker stops).
fn publish(
    shared: &Shared,
    store: Option<&Mutex<Store>>,
    announcer: Option<&Announcer>,
    mechanics: &MechanicsParams,
    snapshot: Snapshot,
) -> bool {
    let version = snapshot.version;
    if let Some(store) = store {
        let recorded = store
            .lock()
            .map_err(|_| "the store's lock is poisoned".to_string())
            .and_then(|mut s| {
                s.record_model(version, &snapshot.objects)
                    .map_err(|e| e.to_string())
            });
        if let Err(e) = recorded {
            warn!("cannot record model {version}: {e}");
        }
    }
    let snapshot = Arc::new(snapshot);
    match shared.current.write() {
        Ok(mut current) => *current = Some(Arc::clone(&snapshot)),
        Err(_) => return false,
    }
    if let Some(a) = announcer {
        a.announce(&snapshot, &mechanics.limits);
    }
    true
}

/// When frames stop coming for this long with fewer than `fuse_frames` gathered, the
/// model is built from those (a recording that ends, a camera that stops).
pub const QUIET: Duration = Duration::from_millis(200);

/// Adds `frame` to `window`, the frames of one model. The window starts over with it when
/// it is of another camera, size or pose (only those fuse), or, given the noise and the
/// change test as `scene`, when it differs from the last frame gathered beyond the noise: the scene changed again while the window filled (a daemon that missed frames
/// between would otherwise fuse the frame before a removal with the one after it).
fn gather(window: &mut Vec<Frame>, frame: Frame, scene: Option<(&NoiseModel, &ChangeParams)>) {
    let continues = window.last().is_none_or(|last| {
        same_view(&last.header, &frame.header)
            && scene.is_none_or(|(noise, params)| same_scene(last, &frame, noise, params))
    });
    if !continues {
        window.clear();
    }
    window.push(frame);
}

/// Whether `later` shows the scene of `earlier` (of the same view): no tile of it differs
/// from `earlier` beyond the noise ([`compare`], frame against frame).
fn same_scene(earlier: &Frame, later: &Frame, noise: &NoiseModel, params: &ChangeParams) -> bool {
    let scale = earlier.header.depth_scale_m;
    let earlier_m: Vec<f32> = earlier
        .depth
        .iter()
        .map(|&d| if d == 0 { f32::NAN } else { d as f32 * scale })
        .collect();
    let h = &later.header;
    let between = Depths {
        model_m: &earlier_m,
        frame: &later.depth,
        depth_scale_m: h.depth_scale_m,
        width: h.width as usize,
        fx: h.intrinsics.fx as f64,
    };
    compare(&between, noise, params).none()
}

/// Whether two frames are of one camera, size, depth unit and pose.
fn same_view(a: &FrameHeader, b: &FrameHeader) -> bool {
    (a.width, a.height, a.intrinsics, a.depth_scale_m, a.pose())
        == (b.width, b.height, b.intrinsics, b.depth_scale_m, b.pose())
}

fn fail(shared: &Shared, why: String) {
    warn!("cannot model the pile: {why}");
    shared.failures.fetch_add(1, Ordering::Relaxed);
    if let Ok(mut last) = shared.last_failure.lock() {
        *last = Some(why);
    }
}
