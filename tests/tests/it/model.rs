//! The daemon builds its pile model from the frames it is sent and answers `best`,
//! `objects` and `object` from it: the same answer `stiction analyze` gives offline on the
//! same frames.

use std::time::Duration;

use stiction_shared::ResponseStatus;
use stiction_tests::{Daemon, run_ok};

#[test]
fn the_daemon_models_a_replayed_pile_and_answers_as_analyze_does() {
    let dir = tempfile::tempdir().unwrap();
    let capture = stiction_tests::simulated_capture(dir.path(), 3, 4, 3);

    let daemon = Daemon::start("model", "[model]\nfuse_frames = 3\nquick_frames = 3\n");
    let client = daemon.client();
    let watcher = stiction_client::ModelWatcher::connect(&daemon.names, None).unwrap();
    // Before any frame: no model, said so.
    match client.best(None, Duration::from_secs(2)) {
        Err(stiction_client::QueryError::Refused { status, body }) => {
            assert_eq!(status, ResponseStatus::NoModel);
            assert!(body.message.contains("no model"), "{}", body.message);
        }
        other => panic!("expected NoModel, got {other:?}"),
    }
    // A client waits for the first model while the frames come.
    let names = daemon.names.clone();
    let waiter = std::thread::spawn(move || {
        let c = stiction_client::QueryClient::connect(&names, None).unwrap();
        c.wait_for_version(0, Duration::from_secs(60))
            .map(|a| a.body)
    });
    // Paced, so that the model's worker takes all three frames.
    daemon.replay(&capture);
    let status = daemon.status_when(Duration::from_secs(60), |s| s.model_version >= 1);
    assert_eq!(status.model_version, 1, "{status:?}");
    assert_eq!(waiter.join().unwrap().unwrap(), 1);
    // A wait with nothing coming ends at its deadline, said so.
    match client.wait_for_version(1, Duration::from_millis(300)) {
        Err(stiction_client::QueryError::Refused { status, body }) => {
            assert_eq!(status, ResponseStatus::StaleModel);
            assert!(body.age_ms.is_some(), "{body:?}");
        }
        other => panic!("expected StaleModel, got {other:?}"),
    }
    // The same from the command line: a model newer than 0 is there; none newer than 1
    // comes, which exits 1 naming the versions.
    let out = run_ok(
        "stiction",
        &["--prefix", &daemon.prefix, "wait", "--after", "0", "--json"],
        Duration::from_secs(10),
    );
    let waited: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(waited["model_version"], 1, "{waited}");
    assert_eq!(waited["frame_sequence"], 3, "{waited}");
    let out = stiction_tests::run(
        "stiction",
        &["--prefix", &daemon.prefix, "wait", "--timeout-s", "0.3"],
        Duration::from_secs(10),
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("no model after version 1"), "{err}");

    let objects = client.objects(Duration::from_secs(2)).unwrap();
    assert_eq!(objects.header.model_version, 1);
    assert_eq!(objects.header.frame_sequence, 3);
    let best = client.best(None, Duration::from_secs(2)).unwrap().body;
    // The change was announced, with the same best.
    let m = watcher
        .next(Duration::from_secs(5))
        .unwrap()
        .expect("model 1 announced");
    assert_eq!((m.model_version, m.frame_sequence), (1, 3));
    assert_eq!(m.objects as usize, objects.body.len());
    assert_eq!(m.best_object, best.as_ref().map_or(0, |b| b.object));

    // The same frames offline.
    let out = run_ok(
        "stiction",
        &[
            "analyze",
            capture.to_str().unwrap(),
            "--frames",
            "3",
            "--json",
        ],
        Duration::from_secs(60),
    );
    let offline: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let offline_objects = offline["objects"].as_array().unwrap();
    assert_eq!(objects.body.len(), offline_objects.len());
    // Ids are the daemon's own (1, 2, … in a first model), the objects the same: match
    // them by centre of mass.
    for o in &objects.body {
        let twin = offline_objects
            .iter()
            .find(|x| {
                let c: Vec<f64> = x["centre_of_mass"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap())
                    .collect();
                (0..3).all(|i| (c[i] - o.centre_of_mass[i]).abs() < 1e-9)
            })
            .unwrap_or_else(|| panic!("object {} at {:?} offline", o.id, o.centre_of_mass));
        // The same code on the same frames (sums in hash order differ in the last bits).
        let (a, b) = (
            twin["effort"]["newtons"].as_f64(),
            o.effort.as_ref().unwrap().newtons[1],
        );
        assert_eq!(a.is_some(), b.is_some(), "object {}", o.id);
        if let (Some(a), Some(b)) = (a, b) {
            assert!(
                (a - b).abs() <= 1e-9 * a.abs().max(1.0),
                "object {}: {a} vs {b}",
                o.id
            );
        }
        assert_eq!(twin["feasible"].as_bool(), Some(o.feasible));
        assert!(o.manifold.is_empty(), "objects come without manifolds");
    }
    match (&best, offline["best"].is_null()) {
        (None, true) => {}
        (Some(b), false) => {
            let offline_n = offline["best"]["newtons"].as_f64().unwrap();
            assert!((b.newtons - offline_n).abs() <= 1e-9 * offline_n.max(1.0));
            // One object, with its manifold.
            let one = client
                .object(b.object, Duration::from_secs(2))
                .unwrap()
                .body;
            assert_eq!(one.id, b.object);
            // The Fibonacci samples, then the certified search's solves.
            let search = stiction_service::mechanics::SearchParams::default();
            assert!(
                (search.samples..=search.max_solves).contains(&one.manifold.len()),
                "{} samples",
                one.manifold.len()
            );
            let least = one
                .manifold
                .iter()
                .filter_map(|m| m.1)
                .fold(f64::INFINITY, f64::min);
            assert!(least >= b.newtons * 0.999, "no sample below the minimum");
        }
        (b, _) => panic!("daemon best {b:?}, offline {}", offline["best"]),
    }
    // The same frames again show nothing changed: the model stands.
    let before = daemon.status().frames_accepted;
    daemon.replay(&capture);
    let s = daemon.status_when(Duration::from_secs(10), |s| s.frames_accepted >= before + 3);
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(daemon.status().model_version, 1, "{s:?}");
    // Another pile in front of the camera is a change: a new model.
    let other_dir = tempfile::tempdir().unwrap();
    let other = stiction_tests::simulated_capture(other_dir.path(), 5, 4, 3);
    daemon.replay(&other);
    let s = daemon.status_when(Duration::from_secs(60), |s| s.model_version >= 2);
    assert_eq!(s.model_version, 2, "{s:?}");
    let ids: Vec<u64> = client
        .objects(Duration::from_secs(2))
        .unwrap()
        .body
        .iter()
        .map(|o| o.id)
        .collect();
    let mut unique = ids.clone();
    unique.sort_unstable();
    unique.dedup();
    assert_eq!(unique.len(), ids.len(), "ids are unique: {ids:?}");
    // Tighter limits than any effort: nothing is feasible.
    assert_eq!(
        client
            .best(Some([0.001, 0.001]), Duration::from_secs(2))
            .unwrap()
            .body,
        None
    );
    // Unknown ids and bad limits are named.
    match client.object(999, Duration::from_secs(2)) {
        Err(stiction_client::QueryError::Refused { status, body }) => {
            assert_eq!(status, ResponseStatus::UnknownId);
            assert!(body.message.contains("999"), "{}", body.message);
        }
        other => panic!("expected UnknownId, got {other:?}"),
    }
    match client.best(Some([-1.0, 5.0]), Duration::from_secs(2)) {
        Err(stiction_client::QueryError::Refused { status, .. }) => {
            assert_eq!(status, ResponseStatus::BadRequest)
        }
        other => panic!("expected BadRequest, got {other:?}"),
    }
}

#[test]
fn frames_that_cannot_be_modelled_are_counted_and_named_and_the_daemon_carries_on() {
    use stiction_client::FramePublisher;
    use stiction_shared::{FrameHeader, Intrinsics, Pose};

    let (w, h) = (64u32, 48u32);
    let daemon = Daemon::start("model-bad", "[model]\nfuse_frames = 2\nquick_frames = 2\n");
    let mut publisher = FramePublisher::new(&daemon.names, None, (w * h) as usize).unwrap();
    // Valid frames of nothing: every pixel without depth, so there is no ground to find.
    let empty = vec![0u16; (w * h) as usize];
    for sequence in 1..=4 {
        let header = FrameHeader::new(
            sequence,
            w,
            h,
            0.001,
            Intrinsics::pinhole(50.0, 50.0, 32.0, 24.0),
            Some(Pose::IDENTITY),
        );
        publisher.publish(header, &empty).unwrap();
        // Each frame taken in before the next is sent: on a loaded machine the daemon's
        // intake can fall behind, and its subscriber keeps only the newest samples (the
        // transport's latest wins, as the model worker's does).
        daemon.status_when(Duration::from_secs(10), |s| s.frames_received >= sequence);
    }
    let client = daemon.client();
    let refused = stiction_tests::wait_for(Duration::from_secs(10), || {
        match client.best(None, Duration::from_secs(2)) {
            Err(stiction_client::QueryError::Refused { status, body })
                if body.message.contains("could not be modelled") =>
            {
                Some((status, body.message))
            }
            _ => None,
        }
    });
    let (status, message) = refused.expect("the daemon names why it has no model");
    assert_eq!(status, ResponseStatus::NoModel);
    assert!(message.contains("support plane"), "{message}");
    // Still answering, and every frame taken in (the last may still be on its way when
    // the refusal comes: the first two frames fused made it). On a loaded machine a frame
    // can be superseded by the next before the model worker takes it (latest wins): it is
    // then counted dropped, never lost or rejected.
    let s = daemon.status_when(Duration::from_secs(10), |s| {
        s.frames_received >= 4 && s.frames_accepted + s.frames_dropped >= 4
    });
    assert_eq!(s.frames_received, 4, "{s:?}");
    assert_eq!(s.frames_accepted + s.frames_dropped, 4, "{s:?}");
    assert!(s.frames_rejected.iter().all(|r| r.1 == 0), "{s:?}");
    assert_eq!(s.model_version, 0);
}

#[test]
fn a_daemon_killed_mid_sequence_keeps_its_journal_and_its_ids() {
    use stiction_service::store::Store;

    let dir = tempfile::tempdir().unwrap();
    let capture = stiction_tests::simulated_capture(dir.path(), 3, 4, 3);
    let mut daemon = Daemon::start("crash", "[model]\nfuse_frames = 3\nquick_frames = 3\n");
    let replay = |daemon: &Daemon| {
        daemon.replay(&capture);
        let s = daemon.status_when(Duration::from_secs(60), |s| s.model_version >= 1);
        assert!(s.model_version >= 1, "{s:?}");
    };
    replay(&daemon);
    let client = daemon.client();
    let before = client.objects(Duration::from_secs(2)).unwrap().body;
    assert!(before.len() >= 2, "{before:?}");
    let (taken, kept) = (before[0].id, before[1].id);
    // One taken out with the wrench measured while holding it, one that did not come.
    let weight = 9.81 * before[0].mass_kg[1];
    let r = client
        .extracted(
            taken,
            true,
            Some([0.0, 0.0, weight, 0.0, 0.0, 0.0]),
            None,
            Duration::from_secs(5),
        )
        .unwrap()
        .body;
    assert_eq!((r.entry, r.object, r.succeeded), (1, taken, true));
    let measured = r.measured_mass_kg.unwrap();
    assert!((measured - before[0].mass_kg[1]).abs() < 1e-9 * weight.max(1.0));
    assert_eq!(r.inside_interval, Some(true));
    let r = client
        .extracted(kept, false, None, None, Duration::from_secs(5))
        .unwrap()
        .body;
    assert_eq!((r.entry, r.succeeded, r.measured_mass_kg), (2, false, None));
    // An unknown object is named, and not journalled.
    assert!(
        client
            .extracted(999, true, None, None, Duration::from_secs(5))
            .is_err()
    );
    drop(client);

    daemon.kill_and_restart();
    // The journal is complete.
    let journal = Store::open(&daemon.state_dir()).unwrap().journal().unwrap();
    assert_eq!(
        journal
            .iter()
            .map(|e| (e.entry, e.object, e.succeeded))
            .collect::<Vec<_>>(),
        vec![(1, taken, true), (2, kept, false)]
    );
    assert_eq!(journal[0].wrench.unwrap()[2], weight);
    // The same pile again: every object keeps its id, except the one taken out, whose id
    // is never given again (what looks like it now gets a new one).
    replay(&daemon);
    let after = daemon
        .client()
        .objects(Duration::from_secs(2))
        .unwrap()
        .body;
    let max_before = before.iter().map(|o| o.id).max().unwrap();
    for o in &after {
        assert_ne!(o.id, taken, "the id of an object taken out came back");
        // The same frames give the same objects, to within what fusing them differently
        // moves: a loaded machine can delay a frame past the worker's quiet time (200 ms),
        // and the first model is then of fewer frames.
        let distance = |b: &stiction_shared::query::ObjectReport| {
            (0..3)
                .map(|i| (b.centre_of_mass[i] - o.centre_of_mass[i]).powi(2))
                .sum::<f64>()
                .sqrt()
        };
        let old = before
            .iter()
            .min_by(|a, b| distance(a).total_cmp(&distance(b)))
            .filter(|b| distance(b) < 0.02)
            .unwrap_or_else(|| {
                panic!(
                    "object {} at {:?} was not there before: {before:?}",
                    o.id, o.centre_of_mass
                )
            });
        if old.id != taken {
            assert_eq!(o.id, old.id, "object at {:?}", o.centre_of_mass);
        } else {
            assert!(o.id > max_before, "a new id for the look-alike: {}", o.id);
        }
    }
    assert_eq!(after.len(), before.len());
}

#[test]
fn along_a_removal_sequence_the_removed_object_goes_and_the_others_keep_their_ids_and_efforts() {
    // The simulator's removal sequence (pile 4, 6 objects, taken out topmost first, the
    // pile rendered again after each), two frames of each state, through a real daemon.
    let dir = tempfile::tempdir().unwrap();
    let seq = stiction_tests::simulated_sequence(dir.path(), 4, 6, 2, true).unwrap();
    let frames = stiction_tests::sequence_frames(dir.path(), &seq);
    let daemon = Daemon::start("reuse", "[model]\nfuse_frames = 2\nquick_frames = 2\n");
    let client = daemon.client();
    let mut camera = stiction_tests::Camera::new(&daemon, frames[0].depth.len());
    let mut version = 0;
    let mut previous: Option<Vec<stiction_shared::query::ObjectReport>> = None;
    let (mut carried, mut solved, mut judged, mut kept) = (0, 0, 0, 0);
    for step in &seq.steps {
        let shown = stiction_tests::step_frames(&frames, step);
        for f in &shown {
            camera.show(f);
        }
        // The newest model, once it is of this state's frames: then the removal was seen
        // within its two frames.
        let first = camera.sequence() + 1 - shown.len() as u64;
        let objects = loop {
            version = client
                .wait_for_version(version, Duration::from_secs(60))
                .unwrap_or_else(|e| panic!("no model of step {}: {e:?}", step.step))
                .body;
            let a = client.objects(Duration::from_secs(2)).unwrap();
            if a.header.frame_sequence >= first {
                version = a.header.model_version;
                break a.body;
            }
        };
        if let (Some(before), Some(removed)) = (&previous, step.removed) {
            let truth = &seq.steps[step.step - 1].ground_truth;
            // The ids the model placed on the removed object (their centre nearest its
            // true one, within 10 cm): none of them is left.
            let there: Vec<u64> = before
                .iter()
                .filter(|b| stiction_tests::nearest_true(truth, b.centre_of_mass) == Some(removed))
                .map(|b| b.id)
                .collect();
            assert!(
                !there.is_empty(),
                "step {}: the model had no object where true {removed} was: {before:?}",
                step.step
            );
            judged += 1;
            let left = still_there(&objects, &there, truth, removed);
            assert!(
                left.is_empty(),
                "step {}: object {left:?} (true {removed}) still there within two frames \
                 of its removal",
                step.step
            );
            // Every other object the model placed on a true object keeps its id.
            for b in before.iter().filter(|b| !there.contains(&b.id)) {
                let Some(t) = stiction_tests::nearest_true(truth, b.centre_of_mass) else {
                    continue;
                };
                assert!(
                    objects.iter().any(|o| o.id == b.id),
                    "step {}: object {} (true {t}) lost its id after true {removed} was \
                     taken out: the model has {:?}",
                    step.step,
                    b.id,
                    objects.iter().map(|o| o.id).collect::<Vec<_>>()
                );
                kept += 1;
            }
        }
        for o in &objects {
            let Some(e) = &o.effort else { continue };
            if e.assessed_in < version {
                // Taken over: exactly the effort the model before gave the same object.
                carried += 1;
                let before = previous
                    .as_ref()
                    .and_then(|p| p.iter().find(|b| b.id == o.id))
                    .unwrap_or_else(|| panic!("object {} carried an effort from nowhere", o.id));
                assert_eq!(before.effort.as_ref(), Some(e), "object {}", o.id);
            } else {
                // Its neighbourhood changed: solved again for this model.
                assert_eq!(e.assessed_in, version, "object {}", o.id);
                solved += 1;
            }
        }
        previous = Some(objects);
    }
    println!(
        "{judged} removals judged, {kept} other ids kept, {carried} efforts taken over, \
         {solved} solved again"
    );
    assert_eq!(judged, seq.steps.len() - 1, "every removal judged");
    assert!(
        carried >= 1 && solved >= 1 && kept >= judged,
        "{carried} efforts taken over, {solved} solved, {kept} ids kept over {} models",
        seq.steps.len()
    );
}

#[test]
fn objects_keep_their_ids_when_the_camera_moves() {
    // One pile (seed 11), seen from the default camera and then from 20° around it, the
    // pose in every frame. (Its centres of mass move so far between the views that the
    // nearest centre alone renames one of the three objects both views place well.)
    let dir = tempfile::tempdir().unwrap();
    let mut views = Vec::new();
    for (k, degrees) in [0.0, 20.0].into_iter().enumerate() {
        let sub = dir.path().join(format!("view-{k}"));
        let seq = stiction_tests::simulated_view(
            &sub,
            11,
            10,
            2,
            false,
            Some(stiction_tests::orbit(degrees)),
        )
        .unwrap();
        let frames = stiction_tests::sequence_frames(&sub, &seq);
        views.push((frames, seq.steps[0].ground_truth.clone()));
    }
    assert_ne!(
        views[0].0[0].header.pose(),
        views[1].0[0].header.pose(),
        "two camera poses"
    );
    let daemon = Daemon::start("motion", "[model]\nfuse_frames = 2\nquick_frames = 2\n");
    let client = daemon.client();
    let mut camera = stiction_tests::Camera::new(&daemon, views[0].0[0].depth.len());
    let mut version = 0;
    let mut models = Vec::new();
    for (frames, _) in &views {
        for f in frames {
            camera.show(f);
        }
        version = client
            .wait_for_version(version, Duration::from_secs(60))
            .unwrap()
            .body;
        models.push(client.objects(Duration::from_secs(2)).unwrap().body);
    }
    assert_eq!(version, 2, "the moved camera's frames make a new model");
    let nearest = |c: [f64; 3]| stiction_tests::nearest_true(&views[0].1, c);
    let mut both = 0;
    for before in &models[0] {
        let Some(t) = nearest(before.centre_of_mass) else {
            continue;
        };
        let now: Vec<u64> = models[1]
            .iter()
            .filter(|o| nearest(o.centre_of_mass) == Some(t))
            .map(|o| o.id)
            .collect();
        if now.is_empty() {
            continue;
        }
        both += 1;
        assert!(
            now.contains(&before.id),
            "true object {t} was {} before the move and {now:?} after",
            before.id
        );
    }
    assert!(both >= 3, "only {both} objects seen from both places");
}

#[test]
fn measured_extractions_refine_the_density_and_friction_of_the_models_to_come() {
    use stiction_service::refine::RefineParams;

    let dir = tempfile::tempdir().unwrap();
    let capture = stiction_tests::simulated_capture(dir.path(), 3, 4, 3);
    let mut daemon = Daemon::start("refine", "[model]\nfuse_frames = 3\nquick_frames = 3\n");
    daemon.replay(&capture);
    let s = daemon.status_when(Duration::from_secs(60), |s| s.model_version >= 1);
    assert_eq!(
        (s.density_scale, s.friction_scale, s.observations),
        (1.0, 1.0, [0, 0])
    );
    let client = daemon.client();
    let before = client.objects(Duration::from_secs(2)).unwrap().body;
    let (target, effort) = before
        .iter()
        .find_map(|o| {
            let e = o.effort.as_ref()?;
            (!e.relaxed).then_some((o, e.clone()))
        })
        .expect("an object of a pile that stands");
    let least = effort.newtons[1].expect("an effort below the cap");
    // It weighed twice what the model said, and came free at 1.5 times the least effort
    // (of the model's mass) along the direction the model gave.
    let weight = 2.0 * 9.81 * target.mass_kg[1];
    let pull = effort.direction.map(|v| 1.5 * least * v);
    let r = client
        .extracted(
            target.id,
            true,
            Some([0.0, weight, 0.0, 0.0, 0.0, 0.0]),
            Some(pull),
            Duration::from_secs(5),
        )
        .unwrap()
        .body;
    let f = &r.refinement;
    let params = RefineParams::default();
    let density = f.density_observed.expect("the weight observes the density");
    assert!((density - 2.0).abs() < 1e-9, "{f:?}");
    // The posterior of that observation (2 to rounding: its last bit moves the posterior's).
    assert_eq!(f.density_scale, [1.0, params.posterior(&[density])]);
    // The friction fit runs off the query thread; the report says so.
    assert!(f.friction_pending, "{f:?}");
    assert_eq!(f.friction_scale, 1.0);
    assert!(f.notes[0].contains("background"), "{:?}", f.notes);
    // Twice the mass with 1.5 times the force: less friction than modelled (the effort
    // grows with both).
    let s = daemon.status_when(Duration::from_secs(30), |s| s.observations[1] == 1);
    assert_eq!(s.observations, [1, 1], "{s:?}");
    let journal = stiction_service::store::Store::open(&daemon.state_dir())
        .unwrap()
        .journal()
        .unwrap();
    let friction = journal[0].friction_observed.expect("the fit is journaled");
    assert!(friction < 1.0 && friction > params.range[0], "{journal:?}");
    assert_eq!(s.friction_scale, params.posterior(&[friction]));
    assert_eq!(journal[0].breakaway, Some(pull));
    // A failed extraction's measurements observe nothing, said so.
    let other = before.iter().find(|o| o.id != target.id).unwrap();
    let r = client
        .extracted(
            other.id,
            false,
            Some([0.0, 0.0, 50.0, 0.0, 0.0, 0.0]),
            None,
            Duration::from_secs(5),
        )
        .unwrap()
        .body;
    assert_eq!(r.refinement.density_observed, None);
    assert!(
        r.refinement.notes[0].contains("did not come out"),
        "{:?}",
        r.refinement
    );
    // A breakaway with no direction is refused, named.
    match client.extracted(other.id, true, None, Some([0.0; 3]), Duration::from_secs(5)) {
        Err(stiction_client::QueryError::Refused { status, body }) => {
            assert_eq!(status, ResponseStatus::BadRequest);
            assert!(body.message.contains("breakaway"), "{}", body.message);
        }
        other => panic!("expected BadRequest, got {other:?}"),
    }
    let s = daemon.status();
    assert_eq!(
        (s.density_scale, s.friction_scale, s.observations),
        (f.density_scale[1], params.posterior(&[friction]), [1, 1])
    );
    // The same frames again: the pile has not changed, but its priors have, so it is
    // modelled again, every object heavier by the density scale.
    daemon.replay(&capture);
    let s = daemon.status_when(Duration::from_secs(60), |s| s.model_version >= 2);
    assert_eq!(s.model_version, 2, "{s:?}");
    let after = client.objects(Duration::from_secs(2)).unwrap().body;
    let mut compared = 0;
    for o in &after {
        let Some(old) = before
            .iter()
            .find(|b| (0..3).all(|i| (b.centre_of_mass[i] - o.centre_of_mass[i]).abs() < 1e-6))
        else {
            continue;
        };
        compared += 1;
        // Heavier than the prior said: the expected and highest masses take the scale, the
        // lowest stays (the interval only widens).
        let scale = f.density_scale[1];
        for (k, expected) in [1.0, scale, scale].into_iter().enumerate() {
            let ratio = o.mass_kg[k] / old.mass_kg[k];
            assert!(
                (ratio - expected).abs() < 1e-9,
                "object {} mass {k}: {ratio}",
                o.id
            );
        }
    }
    assert_eq!(
        compared,
        before.len(),
        "the same frames give the same objects"
    );
    drop(client);
    // The observations are journaled: a restarted daemon builds with the same scales.
    daemon.kill_and_restart();
    let s = daemon.status();
    assert_eq!(
        (s.density_scale, s.friction_scale, s.observations),
        (f.density_scale[1], params.posterior(&[friction]), [1, 1])
    );
}

#[test]
fn a_removal_is_modelled_from_its_first_frame_then_refined_by_the_next() {
    // The default model: 5 frames fused, a quick model of the first frame that shows a
    // change, here without perception (the frame shows an object taken out and nothing
    // else).
    removal_modelled_at_once_then_refined("", Quick::WithoutPerception);
}

#[test]
fn a_removal_perceived_in_its_region_is_modelled_from_its_first_frame_then_refined() {
    removal_modelled_at_once_then_refined("[model.removal]\nenabled = false\n", Quick::InItsRegion);
}

#[test]
fn a_removal_perceived_in_the_whole_frame_is_modelled_from_its_first_frame_too() {
    removal_modelled_at_once_then_refined(
        "[model.removal]\nenabled = false\n[model.region]\nenabled = false\n",
        Quick::Whole,
    );
}

/// The ids of `there` (the ones the model placed on true object `removed` of `truth`, the
/// pile before it was taken out) that `objects` still has where it was: nearest it among
/// the objects of `truth`. An id that now sits on another true object is not the removed
/// object left behind: a segment that straddled both, and kept the id on the one that
/// stayed (whose id, if it had another, the id checks find lost).
fn still_there(
    objects: &[stiction_shared::query::ObjectReport],
    there: &[u64],
    truth: &stiction_sim::truth::Truth,
    removed: usize,
) -> Vec<u64> {
    objects
        .iter()
        .filter(|o| there.contains(&o.id))
        .filter(|o| stiction_tests::nearest_true(truth, o.centre_of_mass) == Some(removed))
        .map(|o| o.id)
        .collect()
}

/// Shows `frames` round and round until the daemon's model is fused from `fused` of them
/// (a frame counts only when it finds the worker idle), for a minute at most.
fn show_until_fused(
    camera: &mut stiction_tests::Camera,
    daemon: &Daemon,
    frames: &[&stiction_client::recording::RecordedFrame],
    fused: u32,
) {
    let started = std::time::Instant::now();
    for f in frames.iter().cycle() {
        camera.show(f);
        if daemon.status().model_frames == fused || started.elapsed() > Duration::from_secs(60) {
            break;
        }
    }
}

/// How the model of the first frame after a removal is built.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Quick {
    /// The model before, without the object ([model.removal]).
    WithoutPerception,
    /// The model before, with the region that changed perceived again ([model.region]).
    InItsRegion,
    /// The whole frame perceived.
    Whole,
}

/// Pile 5 through a daemon with `config`: its first removal is gone in the model of the
/// first frame after it (built as `quick` says), and every other object keeps its id.
/// Unless the whole frame was perceived, the frames that follow refine that model (they
/// perceive again what the quick model changed), the object stays gone and the ids stay
/// too.
fn removal_modelled_at_once_then_refined(config: &str, quick_path: Quick) {
    // (Pile 5: perception places the object taken out first within 10 cm.) Five frames of
    // each state, as many as are fused: with six, which five a model fuses depends on which
    // ones a busy worker skipped, and one such set segments a neighbour together with the
    // object taken out (seen under a parallel test run: its id stayed, on the neighbour).
    let dir = tempfile::tempdir().unwrap();
    let seq = stiction_tests::simulated_sequence(dir.path(), 5, 6, 5, true).unwrap();
    let frames = stiction_tests::sequence_frames(dir.path(), &seq);
    let of_step = |k: usize| stiction_tests::step_frames(&frames, &seq.steps[k]);
    let daemon = Daemon::start("quick", config);
    let client = daemon.client();
    let mut camera = stiction_tests::Camera::new(&daemon, frames[0].depth.len());
    // The whole pile: a quick model of its first frame, refined by the next five (the
    // frames come round again until five of them found the worker idle).
    show_until_fused(&mut camera, &daemon, &of_step(0), 5);
    let s = daemon.status();
    assert_eq!(s.model_frames, 5, "{s:?}");
    // The worker took at least the quick model's frame and the five it fused after; every
    // one of those five showed the quick model's pile unchanged.
    assert!(
        s.frames_modelled >= 6 && s.frames_modelled <= s.frames_accepted && s.frames_unchanged >= 5,
        "{s:?}"
    );
    let v0 = s.model_version;
    assert!(v0 >= 2, "a quick model, then the refined one: {s:?}");
    let before = client.objects(Duration::from_secs(2)).unwrap().body;
    // The ids the model placed on the first object taken out (their centre nearest its
    // true one, within 10 cm).
    let removed = seq.steps[1].removed.unwrap();
    let truth = &seq.steps[0].ground_truth;
    let there: Vec<u64> = before
        .iter()
        .filter(|o| stiction_tests::nearest_true(truth, o.centre_of_mass) == Some(removed))
        .map(|o| o.id)
        .collect();
    assert!(
        !there.is_empty(),
        "the model had the object taken out: {before:?}"
    );
    // One frame after the removal: modelled from it alone, the object is gone.
    let step1 = of_step(1);
    let (edits, regions) = {
        let s = daemon.status();
        (s.removals_modelled, s.regions_modelled)
    };
    camera.show(step1[0]);
    let quick = client
        .wait_for_version(v0, Duration::from_secs(60))
        .unwrap()
        .body;
    let s = daemon.status();
    assert_eq!((s.model_version, s.model_frames), (quick, 1), "{s:?}");
    assert_eq!(
        (s.removals_modelled - edits, s.regions_modelled - regions),
        (
            u64::from(quick_path == Quick::WithoutPerception),
            u64::from(quick_path == Quick::InItsRegion)
        ),
        "{s:?}"
    );
    let after = client.objects(Duration::from_secs(2)).unwrap().body;
    let left = still_there(&after, &there, truth, removed);
    assert!(
        left.is_empty(),
        "object {left:?} still there a frame after its removal"
    );
    let placed: Vec<_> = before
        .iter()
        .filter(|b| !there.contains(&b.id))
        .filter_map(|b| Some((b.id, stiction_tests::nearest_true(truth, b.centre_of_mass)?)))
        .collect();
    assert!(!placed.is_empty(), "no other object placed");
    for (id, t) in &placed {
        assert!(
            after.iter().any(|o| o.id == *id),
            "object {id} (true {t}) lost its id in the quick model"
        );
    }
    if quick_path == Quick::Whole {
        return;
    }
    // Frames of the same scene refine it, and it stays gone.
    show_until_fused(&mut camera, &daemon, &step1[1..], 5);
    let s = daemon.status();
    assert!(s.model_version > quick && s.model_frames == 5, "{s:?}");
    // The refining frames perceived only what the quick model changed.
    assert!(
        s.regions_modelled - regions > u64::from(quick_path == Quick::InItsRegion),
        "the refined model was perceived whole: {s:?}"
    );
    println!(
        "refined: model {} after the quick model {quick}",
        s.model_version
    );
    let refined = client.objects(Duration::from_secs(2)).unwrap().body;
    let left = still_there(&refined, &there, truth, removed);
    assert!(left.is_empty(), "object {left:?} back in the refined model");
    // Every object the refined model places on the same true object as before keeps its
    // id (as in the camera-motion test: perception of other noisy frames may not find an
    // object again, or find it as two, and then there is no id to keep).
    let truth_after = &seq.steps[1].ground_truth;
    let mut found_again = 0;
    for (id, t) in &placed {
        let on_it: Vec<u64> = refined
            .iter()
            .filter(|o| stiction_tests::nearest_true(truth_after, o.centre_of_mass) == Some(*t))
            .map(|o| o.id)
            .collect();
        if on_it.is_empty() {
            println!("true object {t} (id {id} before) not placed by the refined model");
            continue;
        }
        found_again += 1;
        assert!(
            on_it.contains(id),
            "object {id} (true {t}) lost its id in the refined model: it is {on_it:?} now"
        );
    }
    assert!(
        found_again >= 1,
        "the refined model places none of {placed:?}"
    );
}

/// Hands `frame` (numbered `sequence`) to `modeller`'s worker, and waits until it has
/// taken it and judged it: a new model when `model`, else a frame of the current model's
/// scene. The frames come one by one, none skipped, so what each model fuses is fixed.
fn hand_over(
    modeller: &stiction_service::model::Modeller,
    frame: &stiction_client::recording::RecordedFrame,
    sequence: u64,
    model: bool,
) {
    let version = || modeller.snapshot().map_or(0, |s| s.version);
    let (v, unchanged) = (version(), modeller.unchanged());
    let mut header = frame.header;
    header.sequence = sequence;
    modeller.offer(stiction_service::model::Frame {
        header,
        depth: frame.depth.clone(),
    });
    let judged = stiction_tests::wait_for(Duration::from_secs(60), || {
        (modeller.wants_frame() && (version() > v || (!model && modeller.unchanged() > unchanged)))
            .then_some(())
    });
    assert!(
        judged.is_some(),
        "frame {sequence} not judged within a minute"
    );
}

#[test]
fn an_object_segmented_with_a_neighbour_in_one_model_gets_its_id_back_when_split_again() {
    // Pile 5 after its first removal, refined in two models: the frames stop coming after
    // four of them (a camera that stalls, or a busy test machine: seen in CI), and those
    // four segment true object 4 together with the pallet beside it, under the pallet's
    // id; the next five split them again. The object takes its id back.
    let dir = tempfile::tempdir().unwrap();
    let seq = stiction_tests::simulated_sequence(dir.path(), 5, 6, 5, true).unwrap();
    let frames = stiction_tests::sequence_frames(dir.path(), &seq);
    let of_step = |k: usize| stiction_tests::step_frames(&frames, &seq.steps[k]);
    let config = stiction_service::config::DaemonConfig::parse(
        "[model.removal]\nenabled = false\n",
        std::path::Path::new("test"),
    )
    .unwrap();
    let modeller = stiction_service::model::Modeller::spawn(
        config.perception,
        config.mechanics,
        config.model,
        None,
        None,
    );
    let mut sequence = 0;
    let mut show = |k: &[(usize, usize)]| {
        for (i, &(step, frame)) in k.iter().enumerate() {
            sequence += 1;
            hand_over(&modeller, of_step(step)[frame], sequence, i + 1 == k.len());
        }
        modeller.snapshot().expect("a model")
    };
    // The whole pile (a quick model of one frame, refined by five), then the quick model
    // of the first frame after the removal.
    show(&[(0, 0)]);
    let before = show(&[(0, 1), (0, 2), (0, 3), (0, 4), (0, 0)]);
    assert_eq!(before.frames, 5);
    show(&[(1, 0)]);
    // Four frames, then none: their model.
    let four = show(&[(1, 1), (1, 2), (1, 4), (1, 1)]);
    let five = show(&[(1, 2), (1, 3), (1, 4), (1, 1), (1, 2)]);
    assert_eq!((four.frames, five.frames), (4, 5));
    let truth = &seq.steps[1].ground_truth;
    let on = |s: &stiction_service::model::Snapshot, t: usize| -> Vec<u64> {
        s.objects()
            .iter()
            .filter(|o| stiction_tests::nearest_true(truth, o.centre_of_mass) == Some(t))
            .map(|o| o.id)
            .collect()
    };
    let id = on(&before, 4);
    assert_eq!(id.len(), 1, "one object on true object 4 before");
    // What this test is about: the four frames' model has no object of that id.
    assert!(
        four.objects().iter().all(|o| o.id != id[0]),
        "the four frames no longer merge true object 4 with a neighbour: {:?}",
        four.objects()
            .iter()
            .map(|o| (o.id, o.centre_of_mass))
            .collect::<Vec<_>>()
    );
    assert_eq!(on(&five, 4), id, "true object 4 after the split");
}

#[test]
fn frames_gathered_for_a_model_are_never_of_two_scenes() {
    // Models of two frames, removals perceived like any change: the frame after the first
    // removal, then two after the second. A daemon that fused the first two (each differs
    // from the model) would build a model of two scenes at once, in which an object taken
    // out can still stand (seen under load in `stiction-eval removal`, pile 3).
    let dir = tempfile::tempdir().unwrap();
    let seq = stiction_tests::simulated_sequence(dir.path(), 3, 6, 2, true).unwrap();
    let frames = stiction_tests::sequence_frames(dir.path(), &seq);
    let of_step = |k: usize| stiction_tests::step_frames(&frames, &seq.steps[k]);
    let daemon = Daemon::start(
        "scenes",
        "[model]\nfuse_frames = 2\nquick_frames = 2\n[model.removal]\nenabled = false\n",
    );
    let client = daemon.client();
    let mut camera = stiction_tests::Camera::new(&daemon, frames[0].depth.len());
    show_until_fused(&mut camera, &daemon, &of_step(0), 2);
    let v0 = daemon.status().model_version;
    assert_eq!(daemon.status().model_frames, 2);
    camera.show(of_step(1)[0]);
    let (step2, shown) = (of_step(2), camera.sequence() + 1);
    camera.show(step2[0]);
    camera.show(step2[1]);
    let first = client
        .wait_for_version(v0, Duration::from_secs(60))
        .unwrap();
    let objects = client.objects(Duration::from_secs(2)).unwrap();
    assert_eq!(objects.header.model_version, first.body, "one model since");
    // The first model since is of the second removal's two frames, not of the frame
    // before them fused with the first.
    assert_eq!(
        objects.header.frame_sequence,
        shown + 1,
        "the first model after frame {shown} of the second removal"
    );
    assert_eq!(daemon.status().model_frames, 2);
}
