//! Real librealsense recordings read back bit-exactly.

use stiction_client::recording::{self, Format};
use stiction_tests::realsense_fixture;

fn f32_bits(v: &serde_json::Value) -> f32 {
    f32::from_bits(v.as_u64().expect("bits") as u32)
}

fn check_format(ext: &str, format: Format) {
    let (path, meta, expected) = realsense_fixture(ext);
    let rec = recording::open(&path).unwrap();
    assert_eq!(rec.format, format);
    let frames: Vec<_> = rec.map(|f| f.unwrap()).collect();
    assert_eq!(
        frames.len(),
        expected.len(),
        "frame count of {}",
        path.display()
    );
    assert_eq!(frames.len() as u64, meta["frames"].as_u64().unwrap());
    let intr = &meta["intrinsics_f32_bits"];
    let coeffs: Vec<f32> = meta["coeffs_f32_bits"]
        .as_array()
        .unwrap()
        .iter()
        .map(f32_bits)
        .collect();
    for (i, (frame, want)) in frames.iter().zip(&expected).enumerate() {
        let h = &frame.header;
        assert_eq!(h.width as u64, meta["width"].as_u64().unwrap());
        assert_eq!(h.height as u64, meta["height"].as_u64().unwrap());
        assert_eq!(
            h.depth_scale_m.to_bits(),
            f32_bits(&meta["depth_scale_f32_bits"]).to_bits(),
            "depth scale"
        );
        assert_eq!(
            h.intrinsics.fx.to_bits(),
            f32_bits(&intr[0]).to_bits(),
            "fx"
        );
        assert_eq!(
            h.intrinsics.fy.to_bits(),
            f32_bits(&intr[1]).to_bits(),
            "fy"
        );
        assert_eq!(
            h.intrinsics.ppx.to_bits(),
            f32_bits(&intr[2]).to_bits(),
            "ppx"
        );
        assert_eq!(
            h.intrinsics.ppy.to_bits(),
            f32_bits(&intr[3]).to_bits(),
            "ppy"
        );
        assert_eq!(
            h.intrinsics.model as u64,
            meta["model"].as_u64().unwrap(),
            "model"
        );
        let got: Vec<u32> = h.intrinsics.coeffs.iter().map(|c| c.to_bits()).collect();
        let want_coeffs: Vec<u32> = coeffs.iter().map(|c| c.to_bits()).collect();
        assert_eq!(got, want_coeffs, "coefficients");
        assert_eq!(h.check(frame.depth.len()), Ok(()));
        assert!(
            frame.depth == *want,
            "frame {i} of {} differs from librealsense's playback",
            path.display()
        );
    }
}

#[test]
fn ros1_bags_read_bit_exactly() {
    check_format("bag", Format::Bag);
}

#[test]
fn ros2_db3_read_bit_exactly() {
    check_format("db3", Format::Db3);
}

#[test]
fn a_truncated_bag_delivers_its_complete_frames_then_names_the_file_and_frame() {
    let (path, _, expected) = realsense_fixture("bag");
    let bytes = std::fs::read(&path).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let cut = dir.path().join("cut.bag");
    // Half the file: inside the depth frames, well before the index.
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let mut good = Vec::new();
    let mut error = None;
    for f in recording::open(&cut).unwrap() {
        match f {
            Ok(f) => good.push(f.depth),
            Err(e) => error = Some(e),
        }
    }
    let e = error.unwrap_or_else(|| panic!("a truncated bag read as {} whole frames", good.len()));
    assert!(good.len() < expected.len());
    assert!(
        good.iter().zip(&expected).all(|(a, b)| a == b),
        "complete frames are exact"
    );
    assert_eq!(e.frame, Some(good.len()), "{e}");
    let text = e.to_string();
    assert!(
        text.starts_with(&format!(
            "{}: frame {}: the bag is cut short",
            cut.display(),
            good.len()
        )),
        "{text}"
    );
}

#[test]
fn a_corrupted_db3_names_the_file() {
    let (path, _, _) = realsense_fixture("db3");
    let mut bytes = std::fs::read(&path).unwrap();
    // Overwrite the middle of the database with garbage.
    let mid = bytes.len() / 2;
    let end = (mid + 4096).min(bytes.len());
    for b in &mut bytes[mid..end] {
        *b = 0xA5;
    }
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.db3");
    std::fs::write(&bad, &bytes).unwrap();
    let result: Result<Vec<_>, _> = recording::open(&bad).and_then(|r| r.collect());
    let e = match result {
        Ok(frames) => panic!("a corrupted db3 read as {} whole frames", frames.len()),
        Err(e) => e,
    };
    assert!(
        e.to_string().starts_with(&format!("{}:", bad.display())),
        "{e}"
    );
}
