//! `generate`'s output: a capture the project reads, truth and labels that agree with it, and
//! a removal sequence whose ids stay put.

use stiction_client::recording;
use stiction_sim::catalogue::Catalogue;
use stiction_sim::output::{self, Options};
use stiction_sim::render::{LABEL_GROUND, LABEL_NONE, Noise, read_labels};

fn options(seed: u64) -> Options {
    Options {
        seed,
        objects: 4,
        frames: 2,
        camera: output::default_camera(),
        noise: Noise::D435,
        pose_known: true,
        remove_sequence: true,
        cap_n: None,
        tolerance_n: 0.05,
    }
}

fn json(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

#[test]
fn a_removal_sequence_is_written_frame_by_frame_with_stable_ids() {
    let dir = tempfile::tempdir().unwrap();
    let opts = options(3);
    let seq = output::generate(&Catalogue::builtin(), &opts, dir.path()).unwrap();
    // One state per object, plus the empty ground at the end.
    assert_eq!(seq.steps.len(), opts.objects + 1);
    let frames: Vec<_> = recording::open(&dir.path().join(&seq.capture))
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(frames.len(), seq.steps.len() * opts.frames);
    let cam = &opts.camera;
    for (k, f) in frames.iter().enumerate() {
        assert_eq!(f.header.sequence, k as u64 + 1);
        assert_eq!((f.header.width, f.header.height), (cam.width, cam.height));
        assert_eq!(f.header.pose(), Some(cam.world_from_camera));
        assert_eq!(f.header.intrinsics, cam.intrinsics());
    }
    // Two frames of one state differ only by noise.
    assert_ne!(frames[0].depth, frames[1].depth);
    let mut previous: Option<Vec<usize>> = None;
    for step in &seq.steps {
        let truth = json(&dir.path().join(&step.truth));
        let ids: Vec<usize> = truth["objects"]
            .as_array()
            .unwrap()
            .iter()
            .map(|o| o["id"].as_u64().unwrap() as usize)
            .collect();
        assert_eq!(ids, step.objects);
        let (_, _, labels) = read_labels(&dir.path().join(&step.labels)).unwrap();
        for &l in &labels {
            assert!(
                l == LABEL_GROUND || l == LABEL_NONE || ids.contains(&(l as usize)),
                "step {}: label {l} is no object",
                step.step
            );
        }
        if let Some(prev) = previous {
            let gone = step.removed.unwrap();
            let mut expected = prev.clone();
            expected.retain(|&id| id != gone);
            assert_eq!(ids, expected, "step {}: only object {gone} left", step.step);
            assert!(
                !labels.contains(&(gone as u16)),
                "object {gone} is still seen"
            );
        }
        let sequences: Vec<u64> = truth["frames"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap())
            .collect();
        assert_eq!(sequences, step.frames);
        previous = Some(ids);
    }
    // The last state is bare ground.
    let (_, _, labels) = read_labels(&dir.path().join(&seq.steps.last().unwrap().labels)).unwrap();
    assert!(labels.iter().all(|&l| l == LABEL_GROUND || l == LABEL_NONE));
}

#[test]
fn the_same_seed_gives_the_same_output() {
    let opts = Options {
        remove_sequence: false,
        ..options(5)
    };
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    output::generate(&Catalogue::builtin(), &opts, a.path()).unwrap();
    output::generate(&Catalogue::builtin(), &opts, b.path()).unwrap();
    for file in ["truth.json", "labels.png"] {
        assert_eq!(
            std::fs::read(a.path().join(file)).unwrap(),
            std::fs::read(b.path().join(file)).unwrap(),
            "{file}"
        );
    }
    let depth = |d: &std::path::Path| -> Vec<Vec<u16>> {
        recording::open(&d.join("capture.stcap"))
            .unwrap()
            .map(|f| f.unwrap().depth)
            .collect()
    };
    assert_eq!(depth(a.path()), depth(b.path()));
}

#[test]
fn frames_without_a_pose_say_so() {
    let opts = Options {
        remove_sequence: false,
        pose_known: false,
        frames: 1,
        ..options(2)
    };
    let dir = tempfile::tempdir().unwrap();
    output::generate(&Catalogue::builtin(), &opts, dir.path()).unwrap();
    let frame = recording::open(&dir.path().join("capture.stcap"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap();
    assert_eq!(frame.header.pose(), None);
    assert_eq!(
        json(&dir.path().join("truth.json"))["camera"]["pose_in_frames"],
        false
    );
}
