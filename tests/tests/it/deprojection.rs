//! Deprojection against librealsense's own `rs2_deproject_pixel_to_point`, computed by
//! pyrealsense2 in the fixture step: every valid pixel of a real recording, read by our own
//! reader, and a pixel grid for every distortion model.

use stiction_client::recording;
use stiction_service::perception::deproject::{RayTable, deproject_pixel};
use stiction_shared::{DistortionModel, Intrinsics};
use stiction_tests::realsense_fixture;

/// What the issue asks: librealsense's point to 1e-5 m.
const TOLERANCE_M: f32 = 1e-5;

fn f32_of(v: &serde_json::Value) -> f32 {
    f32::from_bits(v.as_u64().expect("f32 bits") as u32)
}

/// A JSON array of numbers, as f32.
fn f32s(v: &serde_json::Value) -> Vec<f32> {
    v.as_array()
        .expect("an array")
        .iter()
        .map(|x| x.as_f64().expect("a number") as f32)
        .collect()
}

fn every_pixel_of_the_recording_deprojects_as_librealsense_does(ext: &str) {
    let (path, meta, _) = realsense_fixture(ext);
    let frames: Vec<_> = recording::open(&path)
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    let h = &frames[0].header;
    assert_eq!(
        h.intrinsics.distortion(),
        Some(DistortionModel::BrownConrady),
        "the fixture records Brown-Conrady"
    );
    let table = RayTable::new(&h.intrinsics, h.width, h.height).unwrap();
    let mut cloud = Vec::new();
    let (mut checked, mut worst) = (0, 0.0f32);
    let references = meta["frame_deprojection"].as_array().unwrap();
    let mut by_frame = vec![Vec::new(); frames.len()];
    for r in references {
        let r = r.as_array().unwrap();
        by_frame[r[0].as_u64().unwrap() as usize].push(r.clone());
    }
    for (frame, refs) in frames.iter().zip(&by_frame) {
        table.deproject(&frame.depth, frame.header.depth_scale_m, &mut cloud);
        let valid = frame.depth.iter().filter(|&&d| d != 0).count();
        assert_eq!(refs.len(), valid, "a reference for every valid pixel");
        for r in refs {
            let (u, v) = (
                r[1].as_u64().unwrap() as usize,
                r[2].as_u64().unwrap() as usize,
            );
            let want = [f32_of(&r[3]), f32_of(&r[4]), f32_of(&r[5])];
            let got = cloud[v * h.width as usize + u];
            for k in 0..3 {
                let e = (got[k] - want[k]).abs();
                worst = worst.max(e);
                assert!(
                    e <= TOLERANCE_M,
                    "{ext} pixel ({u}, {v}): {got:?}, librealsense {want:?}"
                );
            }
            checked += 1;
        }
    }
    assert!(checked > 10_000, "{checked} pixels checked");
    eprintln!("{ext}: {checked} pixels, worst difference {worst:e} m");
}

#[test]
fn bag_pixels_deproject_as_librealsense_does() {
    every_pixel_of_the_recording_deprojects_as_librealsense_does("bag");
}

#[test]
fn db3_pixels_deproject_as_librealsense_does() {
    every_pixel_of_the_recording_deprojects_as_librealsense_does("db3");
}

#[test]
fn every_distortion_model_deprojects_as_librealsense_does() {
    for ext in ["bag", "db3"] {
        let (_, meta, _) = realsense_fixture(ext);
        let cases = meta["deprojection"].as_array().unwrap();
        let mut models = Vec::new();
        for case in cases {
            let k = f32s(&case["intrinsics"]);
            let c = f32s(&case["coeffs"]);
            let intrinsics = Intrinsics {
                fx: k[0],
                fy: k[1],
                ppx: k[2],
                ppy: k[3],
                model: case["rs2_model"].as_u64().unwrap() as u32,
                coeffs: [c[0], c[1], c[2], c[3], c[4]],
            };
            models.push(intrinsics.distortion().unwrap());
            let mut worst = 0.0f32;
            for p in case["points"].as_array().unwrap() {
                let px = f32s(&p["pixel"]);
                let pixel = [px[0], px[1]];
                let depth = p["depth"].as_f64().unwrap() as f32;
                let want = f32s(&p["point"]);
                let got = deproject_pixel(&intrinsics, pixel, depth);
                for k in 0..3 {
                    worst = worst.max((got[k] - want[k]).abs());
                }
                assert!(
                    (0..3).all(|k| (got[k] - want[k]).abs() <= TOLERANCE_M),
                    "{ext} {}: pixel {pixel:?} at {depth} m: {got:?}, librealsense {want:?}",
                    case["model"]
                );
            }
            eprintln!("{ext} {}: worst difference {worst:e} m", case["model"]);
        }
        for m in DistortionModel::ALL {
            assert!(models.contains(&m), "{ext}: no reference for {m:?}");
        }
    }
}
