//! The daemon's IPC shell: services, one WaitSet loop, systemd notifications.
//!
//! It owns the state and knows no geometry: frames go through [`crate::intake`], queries are
//! answered from that state. One thread, one [`WaitSet`], three attachments — frames (with a
//! deadline that detects a stalled camera), query requests, and a housekeeping tick.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use iceoryx2::active_request::ActiveRequest;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::server::Server;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use stiction_shared::query::{ExtractionReport, LastFrame, ObjectReport, Refinement, encode_body};
use stiction_shared::services::{self, Access, FrameService};
use stiction_shared::{
    ErrorBody, FrameHeader, PROTOCOL_VERSION, QueryKind, QueryRequest, ResponseHeader,
    ResponseStatus, StatusReport, monotonic_now_ns,
};
use tracing::{debug, info, warn};

use crate::config::DaemonConfig;
use crate::intake::{FrameIntake, Verdict};
use crate::latency::LatencyWindow;
use crate::mechanics::G;
use crate::mechanics::Limits;
use crate::model::{Frame, Modeller, Snapshot};
use crate::refine;
use crate::store::{Extraction, Store};
use crate::systemd::Systemd;

/// Stage names of the latency summaries.
pub const STAGE_PUBLISH_TO_RECEIVE: &str = "publish_to_receive";
/// Time from receipt of a frame to the end of its processing.
pub const STAGE_INTAKE: &str = "intake";
/// How often the tick looks for dead processes' iceoryx2 resources. The scan reads every
/// node's files, a millisecond or more; on every 250 ms tick it lands on a frame's arrival
/// often enough to show in the p99 latency.
pub const DEAD_NODE_SCAN: Duration = Duration::from_secs(5);

type FrameSubscriber = Subscriber<ipc::Service, [u16], FrameHeader>;
type QueryServer = Server<ipc::Service, QueryRequest, (), [u8], ResponseHeader>;
/// A friction fit to run off the query thread: the friction scale observed, or why none.
type FrictionFit = Box<dyn FnOnce() -> Result<f64, String> + Send>;
/// A friction fit running: its journal entry, its object, and the thread.
type RunningFit = (u64, u64, std::thread::JoinHandle<Result<f64, String>>);

/// Everything the daemon knows, apart from its IPC ports.
#[derive(Debug)]
struct State {
    config: DaemonConfig,
    started: Instant,
    /// When the tick last looked for dead nodes (`None`: not yet).
    dead_node_scan: Option<Instant>,
    intake: FrameIntake,
    receive_latency: LatencyWindow,
    intake_latency: LatencyWindow,
    last_frame: Option<(FrameHeader, Instant, Option<u32>)>,
    publisher_connected: bool,
    camera_stalled: bool,
    queries_answered: u64,
    bad_requests: u64,
    /// Builds the pile model from the frames, on its own thread.
    modeller: Modeller,
    /// The registry and the journal.
    store: Arc<Mutex<Store>>,
    /// Clients waiting for a newer model, with their deadlines.
    waits: Vec<(ActiveQuery, QueryRequest, Instant)>,
    /// The density and friction scales observed by measured extractions ([`crate::refine`]).
    observed: [Vec<f64>; 2],
    /// Friction fits running off the query thread.
    fits: Vec<RunningFit>,
}

impl State {
    fn new(config: DaemonConfig, store: Arc<Mutex<Store>>) -> Self {
        let window = config.status.latency_window;
        let log_interval = Duration::from_millis(config.frames.reject_log_interval_ms);
        let announce = Some((
            config.names(),
            config.daemon.iceoryx2_config().map(|p| p.to_owned()),
        ));
        let modeller = Modeller::spawn(
            config.perception,
            config.mechanics,
            config.model,
            announce,
            Some(Arc::clone(&store)),
        );
        // The observations journaled before a restart still refine the priors.
        let journal = store
            .lock()
            .map_err(|_| "the store's lock is poisoned".to_string())
            .and_then(|s| s.journal().map_err(|e| e.to_string()))
            .unwrap_or_else(|e| {
                warn!("cannot read the journal's measurements: {e}");
                Vec::new()
            });
        let observed: [Vec<f64>; 2] = [
            journal.iter().filter_map(|e| e.density_observed).collect(),
            journal.iter().filter_map(|e| e.friction_observed).collect(),
        ];
        modeller.set_scales(config.model.refine.scales(&observed));
        Self {
            config,
            started: Instant::now(),
            dead_node_scan: None,
            intake: FrameIntake::new(log_interval),
            receive_latency: LatencyWindow::new(window),
            intake_latency: LatencyWindow::new(window),
            last_frame: None,
            publisher_connected: false,
            camera_stalled: false,
            queries_answered: 0,
            bad_requests: 0,
            modeller,
            store,
            waits: Vec::new(),
            observed,
            fits: Vec::new(),
        }
    }

    /// Takes every waiting frame; processes only the newest valid one.
    fn take_frames(&mut self, subscriber: &FrameSubscriber) {
        let mut newest = None;
        loop {
            let sample = match subscriber.receive() {
                Ok(Some(sample)) => sample,
                Ok(None) => break,
                Err(e) => {
                    warn!("cannot receive frames: {e:?}");
                    break;
                }
            };
            let received_ns = monotonic_now_ns();
            let received = Instant::now();
            let header = *sample.user_header();
            let publisher = sample.origin().value();
            let (verdict, log) =
                self.intake
                    .judge(publisher, &header, sample.payload().len(), received);
            if let Some(log) = log {
                warn!(
                    "rejected frame {} ({}): {}; {} more of this kind since the last report",
                    log.sequence,
                    log.defect.reason(),
                    log.defect,
                    log.suppressed
                );
            }
            if verdict == Verdict::Accept {
                self.receive_latency
                    .record_ns(received_ns.saturating_sub(header.publish_time_ns));
                if newest.is_some() {
                    self.intake.supersede();
                }
                newest = Some((sample, received));
            }
        }
        if let Some((sample, received)) = newest {
            // The payload is read where it lies, in shared memory.
            let digest = self
                .config
                .frames
                .payload_digest
                .then(|| crc32fast::hash(bytemuck::cast_slice::<u16, u8>(sample.payload())));
            self.last_frame = Some((*sample.user_header(), received, digest));
            // The model's worker takes a copy when it is idle; the camera never waits.
            if self.modeller.wants_frame() {
                self.modeller.offer(Frame {
                    header: *sample.user_header(),
                    depth: sample.payload().to_vec(),
                });
            }
            self.camera_stalled = false;
            self.intake_latency
                .record_ns(u64::try_from(received.elapsed().as_nanos()).unwrap_or(u64::MAX));
        }
    }

    fn status(&self) -> StatusReport {
        let scales = self.modeller.scales();
        let snapshot = self.modeller.snapshot();
        let last_frame = self.last_frame.map(|(h, at, digest)| LastFrame {
            sequence: h.sequence,
            age_ms: u64::try_from(at.elapsed().as_millis()).unwrap_or(u64::MAX),
            width: h.width,
            height: h.height,
            depth_scale_m: h.depth_scale_m,
            capture_time_ns: h.capture_time_ns,
            payload_crc32: digest,
            intrinsics: [
                h.intrinsics.fx,
                h.intrinsics.fy,
                h.intrinsics.ppx,
                h.intrinsics.ppy,
            ],
            distortion: (h.intrinsics.model, h.intrinsics.coeffs),
        });
        StatusReport {
            daemon_version: env!("CARGO_PKG_VERSION").to_owned(),
            protocol_version: PROTOCOL_VERSION,
            prefix: self.config.daemon.prefix.clone(),
            pid: std::process::id(),
            uptime_s: self.started.elapsed().as_secs_f64(),
            frames_received: self.intake.received,
            frames_accepted: self.intake.accepted,
            frames_dropped: self.intake.dropped,
            frames_rejected: self.intake.rejected_by_reason(),
            frames_modelled: self.modeller.taken(),
            frames_unchanged: self.modeller.unchanged(),
            last_frame,
            publisher_connected: self.publisher_connected,
            camera_stalled: self.camera_stalled,
            latency: vec![
                self.receive_latency.summary(STAGE_PUBLISH_TO_RECEIVE),
                self.intake_latency.summary(STAGE_INTAKE),
            ],
            queries_answered: self.queries_answered,
            bad_requests: self.bad_requests,
            model_version: snapshot.as_ref().map_or(0, |s| s.version),
            model_frames: snapshot.as_ref().map_or(0, |s| s.frames as u32),
            density_scale: scales.density,
            friction_scale: scales.friction,
            observations: self.observed.each_ref().map(|o| o.len() as u64),
            removals_modelled: self.modeller.removals_modelled(),
            regions_modelled: self.modeller.regions_modelled(),
        }
    }

    /// The status line systemd shows.
    fn status_line(&self) -> String {
        let rejected: u64 = self.intake.rejected.iter().sum();
        let camera = match (self.publisher_connected, self.camera_stalled) {
            (false, _) => "no camera",
            (true, true) => "camera stalled",
            (true, false) => "camera streaming",
        };
        format!(
            "{camera}; frames {} accepted, {} rejected, {} dropped",
            self.intake.accepted, rejected, self.intake.dropped
        )
    }

    /// A refused request, counted as bad: `status` and the error body saying `message`.
    fn refuse(&mut self, status: ResponseStatus, message: String) -> (ResponseStatus, Vec<u8>) {
        self.bad_requests += 1;
        (status, error(message))
    }

    /// Answers one request from `snapshot` (the model when the request arrived): the
    /// response status, and the encoded body.
    fn answer(
        &mut self,
        request: &QueryRequest,
        snapshot: Option<&Snapshot>,
    ) -> (ResponseStatus, Vec<u8>) {
        if request.protocol_version != PROTOCOL_VERSION {
            return self.refuse(
                ResponseStatus::VersionMismatch,
                format!(
                    "the client speaks stiction protocol {}, this daemon {PROTOCOL_VERSION}",
                    request.protocol_version
                ),
            );
        }
        match request.query_kind() {
            None => self.refuse(
                ResponseStatus::BadRequest,
                format!("unknown query kind {}", request.kind),
            ),
            Some(QueryKind::Status) => {
                self.queries_answered += 1;
                (ResponseStatus::Ok, encode_body(&self.status()))
            }
            Some(QueryKind::Extracted) => self.extracted(request, snapshot),
            Some(QueryKind::WaitForVersion) => {
                // Only what `serve` did not hold: a model newer than asked, or a bad timeout.
                if request.timeout_ms > MAX_WAIT_MS {
                    return self.refuse(
                        ResponseStatus::BadRequest,
                        format!(
                            "a wait of {} ms is longer than the {MAX_WAIT_MS} ms allowed",
                            request.timeout_ms
                        ),
                    );
                }
                self.queries_answered += 1;
                let version = snapshot.map_or(0, |s| s.version);
                (ResponseStatus::Ok, encode_body(&version))
            }
            Some(kind) => {
                let Some(snapshot) = snapshot else {
                    self.queries_answered += 1;
                    let (failures, last) = self.modeller.failures();
                    return (
                        ResponseStatus::NoModel,
                        error(match last {
                            Some(why) => format!(
                                "no model yet: {failures} frame set(s) could not be modelled, the last because {why}"
                            ),
                            None => "no model yet: waiting for frames".into(),
                        }),
                    );
                };
                let limits = if request.flags & QueryRequest::FLAG_LIMITS != 0 {
                    let l = Limits {
                        max_force_n: request.max_force_n,
                        max_torque_nm: request.max_torque_nm,
                    };
                    let ok = |v: f64| v.is_finite() && v > 0.0;
                    if !ok(l.max_force_n)
                        || !ok(l.max_torque_nm)
                        || l.max_force_n > self.config.mechanics.cap_n
                    {
                        return self.refuse(
                            ResponseStatus::BadRequest,
                            format!(
                                "limits must be positive and the force at most the cap of {} N, got {} N and {} N·m",
                                self.config.mechanics.cap_n, l.max_force_n, l.max_torque_nm
                            ),
                        );
                    }
                    l
                } else {
                    self.config.mechanics.limits
                };
                self.queries_answered += 1;
                match kind {
                    QueryKind::Best => (ResponseStatus::Ok, encode_body(&snapshot.best(&limits))),
                    QueryKind::Objects => (ResponseStatus::Ok, encode_body(&snapshot.objects())),
                    _ => match snapshot.object(request.object_id) {
                        Some(o) => (ResponseStatus::Ok, encode_body(&o)),
                        None => (
                            ResponseStatus::UnknownId,
                            error(format!(
                                "no object {} in model {} (ids: {:?})",
                                request.object_id,
                                snapshot.version,
                                snapshot.objects.iter().map(|o| o.id).collect::<Vec<_>>()
                            )),
                        ),
                    },
                }
            }
        }
    }

    /// Records a reported extraction in the journal (one transaction, on this thread: the
    /// answer waits for the disk) and answers with the entry.
    fn extracted(
        &mut self,
        request: &QueryRequest,
        snapshot: Option<&Snapshot>,
    ) -> (ResponseStatus, Vec<u8>) {
        let Some(snapshot) = snapshot else {
            self.queries_answered += 1;
            return (
                ResponseStatus::NoModel,
                error("no model yet: no object to report".into()),
            );
        };
        let Some(object) = snapshot.objects.iter().find(|o| o.id == request.object_id) else {
            return self.refuse(
                ResponseStatus::UnknownId,
                format!(
                    "no object {} in model {}",
                    request.object_id, snapshot.version
                ),
            );
        };
        let wrench = (request.flags & QueryRequest::FLAG_WRENCH != 0).then_some(request.wrench);
        if wrench.is_some_and(|w| w.iter().any(|v| !v.is_finite())) {
            return self.refuse(
                ResponseStatus::BadRequest,
                format!("the wrench {:?} is not finite", request.wrench),
            );
        }
        let breakaway =
            (request.flags & QueryRequest::FLAG_BREAKAWAY != 0).then_some(request.breakaway);
        if breakaway.is_some_and(|b| b.iter().any(|v| !v.is_finite()) || b == [0.0; 3]) {
            return self.refuse(
                ResponseStatus::BadRequest,
                format!(
                    "the breakaway force {:?} is not a finite, non-zero force",
                    request.breakaway
                ),
            );
        }
        let succeeded = request.flags & QueryRequest::FLAG_FAILED == 0;
        // Held still after the lift, the wrist carries the object's weight.
        let measured = wrench.map(|w| (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt() / G);
        let (density_observed, fit, mut notes) =
            self.observe(snapshot, object, succeeded, measured, breakaway);
        let entry = Extraction {
            entry: 0,
            object: object.id,
            succeeded,
            wrench,
            breakaway,
            density_observed,
            friction_observed: None,
            model_version: snapshot.version,
            predicted_mass_kg: object.mass_kg,
            recorded_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
        };
        let recorded = self
            .store
            .lock()
            .map_err(|_| "the store's lock is poisoned".to_string())
            .and_then(|mut s| s.record_extraction(&entry).map_err(|e| e.to_string()));
        let number = match recorded {
            Ok(n) => n,
            Err(e) => {
                warn!("cannot journal the extraction of object {}: {e}", object.id);
                return (
                    ResponseStatus::Internal,
                    error(format!("the extraction was not recorded: {e}")),
                );
            }
        };
        if succeeded {
            self.modeller.extracted(object.id);
        }
        // The friction fit solves the pile's mechanics a dozen times: off the query thread.
        let friction_pending = fit.is_some();
        if let Some(fit) = fit {
            let spawned = std::thread::Builder::new()
                .name("stiction-fit".into())
                .spawn(fit);
            match spawned {
                Ok(handle) => {
                    self.fits.push((number, object.id, handle));
                    notes.push(
                        "the friction fit runs in the background: `stiction status` shows the \
                         friction scale once it is done"
                            .into(),
                    );
                }
                Err(e) => notes.push(format!("the friction fit could not start: {e}")),
            }
        }
        // The journaled observations refine the priors of the models to come.
        let before = self.modeller.scales();
        self.observed[0].extend(density_observed);
        let after = self.config.model.refine.scales(&self.observed);
        self.modeller.set_scales(after);
        info!(
            "journal {number}: object {} {}; density scale {:.3} → {:.3}, friction scale {:.3} → {:.3}",
            object.id,
            if succeeded {
                "taken out"
            } else {
                "not taken out"
            },
            before.density,
            after.density,
            before.friction,
            after.friction
        );
        self.queries_answered += 1;
        let report = ExtractionReport {
            entry: number,
            object: object.id,
            succeeded,
            model_version: snapshot.version,
            predicted_mass_kg: object.mass_kg,
            measured_mass_kg: measured,
            inside_interval: measured.map(|m| (object.mass_kg[0]..=object.mass_kg[2]).contains(&m)),
            refinement: Refinement {
                density_observed,
                density_scale: [before.density, after.density],
                friction_scale: after.friction,
                friction_pending,
                notes,
            },
        };
        (ResponseStatus::Ok, encode_body(&report))
    }

    /// What an extraction's measurements observe of the density scale, the friction fit
    /// its breakaway asks for (to run off the query thread), and a note for each
    /// measurement that observes nothing ([`crate::refine`]).
    fn observe(
        &self,
        snapshot: &Snapshot,
        object: &ObjectReport,
        succeeded: bool,
        measured_kg: Option<f64>,
        breakaway: Option<[f64; 3]>,
    ) -> (Option<f64>, Option<FrictionFit>, Vec<String>) {
        let refine = self.config.model.refine;
        let [lo, hi] = refine.range;
        let mut notes = Vec::new();
        if !succeeded && (measured_kg.is_some() || breakaway.is_some()) {
            notes.push(
                "the object did not come out: its measurements observe neither its weight nor \
                 its breakaway"
                    .to_string(),
            );
            return (None, None, notes);
        }
        // The mass the unscaled density prior gives its volume.
        let prior_kg = object.mass_kg[1] / snapshot.scales.density;
        let density = measured_kg.and_then(|m| {
            if !(m > 0.0 && prior_kg > 0.0) {
                notes.push(format!(
                    "a measured mass of {m:.3} kg against a prior of {prior_kg:.3} kg observes no density"
                ));
                return None;
            }
            let s = m / prior_kg;
            if !(lo..=hi).contains(&s) {
                notes.push(format!(
                    "the density observed ({s:.3} of the prior) lies outside {lo}..{hi}: taken as {:.3}",
                    s.clamp(lo, hi)
                ));
            }
            Some(s.clamp(lo, hi))
        });
        let fit = breakaway.and_then(|b| {
            let (pile, k) = snapshot.body_of(object.id)?;
            let pile = pile.clone();
            let current = snapshot.scales.friction;
            let (hops, cap_n) = (self.config.mechanics.hops, self.config.mechanics.cap_n);
            let fit: FrictionFit = Box::new(move || {
                let fit = refine::fit_friction(
                    &pile,
                    k,
                    b,
                    measured_kg,
                    hops,
                    cap_n,
                    [lo / current, hi / current],
                )
                .map_err(|e| format!("the breakaway observes no friction: {e}"))?;
                let s = current * fit.factor;
                if fit.at_limit {
                    warn!(
                        "the breakaway lies beyond what friction scales {lo}..{hi} explain: taken as {s:.3}"
                    );
                }
                Ok(s)
            });
            Some(fit)
        });
        if !refine.enabled && (density.is_some() || fit.is_some()) {
            notes.push("refinement is off ([model.refine] enabled = false): journaled only".into());
        }
        (density, fit, notes)
    }

    /// Takes in the friction fits that have finished: journals each observation and refines
    /// the friction scale of the models to come.
    fn collect_fits(&mut self) {
        if self.fits.iter().all(|f| !f.2.is_finished()) {
            return;
        }
        let (done, running): (Vec<_>, Vec<_>) = std::mem::take(&mut self.fits)
            .into_iter()
            .partition(|f| f.2.is_finished());
        self.fits = running;
        for (entry, object, handle) in done {
            let observed = match handle.join() {
                Ok(Ok(s)) => s,
                Ok(Err(e)) => {
                    warn!("journal {entry} (object {object}): {e}");
                    continue;
                }
                Err(_) => {
                    warn!(
                        "journal {entry} (object {object}): the friction fit failed (please report it)"
                    );
                    continue;
                }
            };
            let recorded = self
                .store
                .lock()
                .map_err(|_| "the store's lock is poisoned".to_string())
                .and_then(|mut s| {
                    s.record_friction(entry, observed)
                        .map_err(|e| e.to_string())
                });
            if let Err(e) = recorded {
                warn!("journal {entry}: cannot record the friction observed: {e}");
                continue;
            }
            let before = self.modeller.scales();
            self.observed[1].push(observed);
            let after = self.config.model.refine.scales(&self.observed);
            self.modeller.set_scales(after);
            info!(
                "journal {entry}: object {object}'s breakaway observes friction × {observed:.3}; \
                 friction scale {:.3} → {:.3}",
                before.friction, after.friction
            );
        }
    }

    fn serve(&mut self, server: &QueryServer) -> usize {
        let mut sent = 0;
        loop {
            let active = match server.receive() {
                Ok(Some(active)) => active,
                Ok(None) => break,
                Err(e) => {
                    warn!("cannot receive requests: {e:?}");
                    break;
                }
            };
            let request = *active.payload();
            let snapshot = self.modeller.snapshot();
            let version = snapshot.as_ref().map_or(0, |s| s.version);
            // A wait for a newer model than there is is answered when one comes, or when
            // its time is up.
            if request.query_kind() == Some(QueryKind::WaitForVersion)
                && request.protocol_version == PROTOCOL_VERSION
                && version <= request.min_version
                && request.timeout_ms <= MAX_WAIT_MS
            {
                let deadline = Instant::now() + Duration::from_millis(request.timeout_ms as u64);
                self.waits.push((active, request, deadline));
                continue;
            }
            let (status, body) = self.answer(&request, snapshot.as_deref());
            sent += usize::from(respond(
                &active,
                &request,
                status,
                &body,
                snapshot.as_deref(),
            ));
        }
        sent + self.answer_waits()
    }

    /// Answers the waits whose model has come or whose time is up.
    fn answer_waits(&mut self) -> usize {
        if self.waits.is_empty() {
            return 0;
        }
        let snapshot = self.modeller.snapshot();
        let version = snapshot.as_ref().map_or(0, |s| s.version);
        let now = Instant::now();
        let mut sent = 0;
        let waits = std::mem::take(&mut self.waits);
        for (active, request, deadline) in waits {
            let (status, body) = if version > request.min_version {
                (ResponseStatus::Ok, encode_body(&version))
            } else if now >= deadline {
                (
                    ResponseStatus::StaleModel,
                    encode_body(&ErrorBody {
                        message: format!(
                            "no model after version {} within {} ms (the model is version {version})",
                            request.min_version, request.timeout_ms
                        ),
                        age_ms: snapshot.as_ref().map(|s| {
                            u64::try_from(s.built.elapsed().as_millis()).unwrap_or(u64::MAX)
                        }),
                    }),
                )
            } else {
                self.waits.push((active, request, deadline));
                continue;
            };
            self.queries_answered += 1;
            sent += usize::from(respond(
                &active,
                &request,
                status,
                &body,
                snapshot.as_deref(),
            ));
        }
        sent
    }

    fn housekeeping(&mut self, node: &Node<ipc::Service>, frames: &FrameService) {
        self.collect_fits();
        if self
            .dead_node_scan
            .is_none_or(|at| at.elapsed() >= DEAD_NODE_SCAN)
        {
            self.dead_node_scan = Some(Instant::now());
            let cleanup = node.try_cleanup_dead_nodes();
            if cleanup.cleanups > 0 {
                info!("cleaned up {} dead iceoryx2 node(s)", cleanup.cleanups);
            }
        }
        let mut alive = Vec::new();
        frames.dynamic_config().list_publishers(|p| {
            alive.push(p.publisher_id.value());
            CallbackProgression::Continue
        });
        let connected = !alive.is_empty();
        if connected != self.publisher_connected {
            info!(
                "frame publisher {}",
                if connected { "connected" } else { "gone" }
            );
        }
        self.publisher_connected = connected;
        self.intake.retain_publishers(|k| alive.contains(&k));
        let stall = Duration::from_millis(self.config.frames.stall_timeout_ms);
        let quiet = self
            .last_frame
            .map_or(self.started.elapsed(), |(_, at, _)| at.elapsed());
        self.set_stalled(connected && quiet >= stall);
    }

    fn set_stalled(&mut self, stalled: bool) {
        if stalled && !self.camera_stalled {
            warn!(
                "camera stalled: no frame for {} ms with a publisher connected",
                self.config.frames.stall_timeout_ms
            );
        }
        self.camera_stalled = stalled;
    }
}

/// The body of an error answer.
fn error(message: String) -> Vec<u8> {
    encode_body(&ErrorBody {
        message,
        age_ms: None,
    })
}

/// The longest a client may wait for a new model, ms.
pub const MAX_WAIT_MS: u32 = 600_000;

type ActiveQuery = ActiveRequest<ipc::Service, QueryRequest, (), [u8], ResponseHeader>;

/// Sends one response; whether it went.
fn respond(
    active: &ActiveQuery,
    request: &QueryRequest,
    status: ResponseStatus,
    body: &[u8],
    snapshot: Option<&Snapshot>,
) -> bool {
    let header = ResponseHeader {
        protocol_version: PROTOCOL_VERSION,
        kind: request.kind,
        status: status as u32,
        reserved: 0,
        model_version: snapshot.map_or(0, |s| s.version),
        frame_sequence: snapshot.map_or(0, |s| s.frame_sequence),
    };
    let sent = active
        .loan_slice_uninit(body.len())
        .map_err(|e| format!("{e:?}"))
        .and_then(|mut response| {
            *response.user_header_mut() = header;
            response
                .write_from_slice(body)
                .send()
                .map_err(|e| format!("{e:?}"))
        });
    if let Err(e) = &sent {
        warn!("cannot send a response: {e}");
    }
    sent.is_ok()
}

/// The daemon's ports.
struct Ports {
    frames: FrameService,
    subscriber: FrameSubscriber,
    frame_listener: Listener<ipc::Service>,
    server: QueryServer,
    query_listener: Listener<ipc::Service>,
    response_notifier: Notifier<ipc::Service>,
}

fn open_ports(node: &Node<ipc::Service>, config: &DaemonConfig) -> Result<Ports> {
    let names = config.names();
    let retry = Duration::from_millis(100);
    let frames = services::with_retries(
        || services::frames(node, &names, Access::OpenOrCreate),
        10,
        retry,
    )?;
    let subscriber = frames
        .subscriber_builder()
        .buffer_size(services::FRAME_BUFFER)
        .create()
        .map_err(|e| anyhow::anyhow!("cannot subscribe to {}: {e:?}", names.frames()))?;
    let frame_listener = services::with_retries(
        || services::event(node, &names.frames(), Access::OpenOrCreate),
        10,
        retry,
    )?
    .listener_builder()
    .create()
    .map_err(|e| anyhow::anyhow!("cannot listen on {}: {e:?}", names.frames()))?;
    let query = services::with_retries(
        || services::query(node, &names, Access::OpenOrCreate),
        10,
        retry,
    )?;
    let server = query
        .server_builder()
        .initial_max_slice_len(4096)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(|e| {
            anyhow::anyhow!(
                "cannot serve {} ({e:?}): is another stictiond running with prefix '{}'?",
                names.query(),
                names.prefix()
            )
        })?;
    let query_listener = services::with_retries(
        || services::event(node, &names.query(), Access::OpenOrCreate),
        10,
        retry,
    )?
    .listener_builder()
    .create()
    .map_err(|e| anyhow::anyhow!("cannot listen on {}: {e:?}", names.query()))?;
    let response_notifier = services::with_retries(
        || services::event(node, &names.query_responses(), Access::OpenOrCreate),
        10,
        retry,
    )?
    .notifier_builder()
    .create()
    .map_err(|e| anyhow::anyhow!("cannot notify on {}: {e:?}", names.query_responses()))?;
    Ok(Ports {
        frames,
        subscriber,
        frame_listener,
        server,
        query_listener,
        response_notifier,
    })
}

/// Runs the daemon until SIGTERM or SIGINT.
pub fn run(config: DaemonConfig) -> Result<()> {
    let systemd = Systemd::from_env();
    let node = services::create_node("stictiond", config.daemon.iceoryx2_config(), true)?;
    let ports = open_ports(&node, &config)?;
    let mut tick = config.tick();
    if let Some(watchdog) = systemd.watchdog_interval() {
        tick = tick.min(watchdog);
    }
    let stall = Duration::from_millis(config.frames.stall_timeout_ms);
    let prefix = config.daemon.prefix.clone();

    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<ipc::Service>()
        .context("cannot create the WaitSet")?;
    let frame_guard = waitset
        .attach_deadline(&ports.frame_listener, stall)
        .context("cannot attach the frame listener")?;
    let query_guard = waitset
        .attach_notification(&ports.query_listener)
        .context("cannot attach the query listener")?;
    let tick_guard = waitset
        .attach_interval(tick)
        .context("cannot attach the housekeeping tick")?;

    let store = Store::open(&config.daemon.state_dir)
        .map_err(|e| anyhow::anyhow!("daemon.state_dir: cannot open the store: {e}"))?;
    let mut state = State::new(config, Arc::new(Mutex::new(store)));
    state.housekeeping(&node, &ports.frames);
    info!(
        "stictiond {} serving prefix '{prefix}'",
        env!("CARGO_PKG_VERSION")
    );
    systemd.ready(&state.status_line());

    let mut on_event = |id: WaitSetAttachmentId<ipc::Service>| {
        if id.has_event_from(&frame_guard) {
            // Take the frames first, so the syscall that drains the wake-ups (without which
            // the WaitSet spins) is not in their latency; then look again for any frame
            // whose wake-up that drain consumed.
            state.take_frames(&ports.subscriber);
            let _ = ports.frame_listener.try_wait(|_| {});
            state.take_frames(&ports.subscriber);
        } else if id.has_missed_deadline(&frame_guard) {
            state.take_frames(&ports.subscriber);
            state.housekeeping(&node, &ports.frames);
        } else if id.has_event_from(&query_guard) {
            let _ = ports.query_listener.try_wait(|_| {});
            if state.serve(&ports.server) > 0
                && let Err(e) = ports.response_notifier.notify()
            {
                warn!("cannot wake clients: {e:?}");
            }
        } else if id.has_event_from(&tick_guard) {
            if state.answer_waits() > 0
                && let Err(e) = ports.response_notifier.notify()
            {
                warn!("cannot wake clients: {e:?}");
            }
            state.housekeeping(&node, &ports.frames);
            systemd.alive(&state.status_line());
        }
        CallbackProgression::Continue
    };

    loop {
        match waitset.wait_and_process_once(&mut on_event) {
            Ok(WaitSetRunResult::TerminationRequest) => break,
            // The first return after a signal; the next call reports what it was.
            Ok(WaitSetRunResult::Interrupt) => debug!("interrupted"),
            Ok(WaitSetRunResult::AllEventsHandled | WaitSetRunResult::StopRequest) => {}
            Err(e) => {
                systemd.stopping();
                anyhow::bail!("the event loop failed: {e:?}");
            }
        }
    }
    info!("stopping: {}", state.status_line());
    systemd.stopping();
    Ok(())
}
