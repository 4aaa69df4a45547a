//! The simulated D435 against analytic geometry: depth, labels, stereo shadow and noise.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;
use stiction_sim::physics::Scene;
use stiction_sim::render::{
    self, Camera, LABEL_GROUND, Noise, look_at, read_labels, rotate, transform, write_labels,
};
use stiction_sim::validate::block;

/// Half extents of the test box, m.
const HALF: [f64; 3] = [0.2, 0.1, 0.075];

/// A box floating at a known pose above the ground (no physics step: it stays exactly there).
fn box_scene() -> (Scene, [f64; 3], [f64; 4]) {
    let mut scene = Scene::new(0.6);
    let pose = Pose::from_parts(
        Vector::new(0.05, -0.03, 0.2),
        Rotation::from_rotation_z(0.4) * Rotation::from_rotation_x(0.15),
    );
    scene.add(&block(5.0, HALF.map(|h| 2.0 * h)), pose);
    scene.refresh();
    let rb = &scene.world.bodies[scene.bodies[0].handle];
    let (t, q) = (rb.translation(), rb.rotation());
    let t = [t.x as f64, t.y as f64, t.z as f64];
    let q = [q.x as f64, q.y as f64, q.z as f64, q.w as f64];
    (scene, t, q)
}

fn camera() -> Camera {
    Camera::d435(look_at([0.3, -0.8, 1.3], [0.0, 0.0, 0.1]).unwrap())
}

fn conj(q: [f64; 4]) -> [f64; 4] {
    [-q[0], -q[1], -q[2], q[3]]
}

/// Where the ray `o + s·d` (d unit) enters the box at (`t`, `q`), by the slab method in f64.
fn ray_box(o: [f64; 3], d: [f64; 3], t: [f64; 3], q: [f64; 4]) -> Option<f64> {
    let ol = rotate(conj(q), [o[0] - t[0], o[1] - t[1], o[2] - t[2]]);
    let dl = rotate(conj(q), d);
    let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
    for k in 0..3 {
        if dl[k].abs() < 1e-15 {
            if ol[k].abs() > HALF[k] {
                return None;
            }
            continue;
        }
        let (a, b) = ((-HALF[k] - ol[k]) / dl[k], (HALF[k] - ol[k]) / dl[k]);
        lo = lo.max(a.min(b));
        hi = hi.min(a.max(b));
    }
    (lo <= hi && lo > 0.0).then_some(lo)
}

/// The analytic view of pixel (u, v): (optical z, hits the box).
fn analytic(cam: &Camera, u: usize, v: usize, t: [f64; 3], q: [f64; 4]) -> (f64, bool) {
    let r = cam.ray(u as f64, v as f64);
    let len = (r[0] * r[0] + r[1] * r[1] + 1.0).sqrt();
    let d = rotate(cam.world_from_camera.rotation_xyzw, r).map(|c| c / len);
    let o = cam.world_from_camera.translation;
    match ray_box(o, d, t, q) {
        Some(s) => (s / len, true),
        None => (-o[2] / d[2] / len, false),
    }
}

#[test]
fn noise_free_depth_of_a_known_box_matches_the_analytic_depth() {
    let (scene, t, q) = box_scene();
    let cam = camera();
    let clean = render::render(&scene, &cam, 0.05);
    let (w, h) = (cam.width as usize, cam.height as usize);
    let (mut box_pixels, mut disagree, mut worst) = (0, 0, 0.0f64);
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let (z, on_box) = analytic(&cam, u, v, t, q);
            let label_on_box = clean.labels[i] == 1;
            if on_box != label_on_box {
                // Only a ray that grazes the silhouette may land either side in f32.
                disagree += 1;
                continue;
            }
            if !on_box {
                assert_eq!(clean.labels[i], LABEL_GROUND, "pixel ({u}, {v})");
            }
            box_pixels += usize::from(on_box);
            worst = worst.max((clean.depth_m[i] - z).abs());
        }
    }
    assert!(box_pixels > 5000, "the box covers {box_pixels} pixels");
    assert!(
        disagree <= 10,
        "{disagree} pixels disagree on what they see"
    );
    assert!(worst <= 1e-4, "worst depth error {worst:e} m");
}

#[test]
fn noise_free_frames_are_the_geometry_quantised_to_the_depth_unit() {
    let (scene, _, _) = box_scene();
    let cam = camera();
    let clean = render::render(&scene, &cam, 0.05);
    let frame = Noise::NONE.apply(&clean, &cam, &mut ChaCha8Rng::seed_from_u64(1));
    for (i, (&d, &z)) in frame.iter().zip(&clean.depth_m).enumerate() {
        assert_eq!(d, (z / cam.depth_unit_m).round() as u16, "pixel {i}");
    }
}

#[test]
fn the_stereo_shadow_is_exactly_where_the_second_imager_is_blocked() {
    let (scene, t, q) = box_scene();
    let cam = camera();
    let baseline = 0.05;
    let clean = render::render(&scene, &cam, baseline);
    let second = transform(&cam.world_from_camera, [baseline, 0.0, 0.0]);
    let (w, h) = (cam.width as usize, cam.height as usize);
    let (mut shadowed, mut disagree) = (0, 0);
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let (z, _) = analytic(&cam, u, v, t, q);
            let r = cam.ray(u as f64, v as f64);
            let p = transform(&cam.world_from_camera, r.map(|c| c * z));
            let to = [p[0] - second[0], p[1] - second[1], p[2] - second[2]];
            let dist = (to[0] * to[0] + to[1] * to[1] + to[2] * to[2]).sqrt();
            let blocked =
                ray_box(second, to.map(|c| c / dist), t, q).is_some_and(|s| s < dist - 1e-3);
            shadowed += usize::from(clean.shadowed[i]);
            disagree += usize::from(blocked != clean.shadowed[i]);
            if clean.shadowed[i] && clean.labels[i] == LABEL_GROUND {
                // The second imager is to the right: the box's shadow on the ground falls
                // left of the box.
                assert!(
                    clean.labels[v * w + u..(v * w + w).min(v * w + u + 120)].contains(&1),
                    "shadowed pixel ({u}, {v}) has no box to its right"
                );
            }
        }
    }
    // The shadow is fx·baseline·(1/z_box − 1/z_ground) ≈ 2.4 px wide along the box's left
    // edge, some 110 rows long.
    assert!(shadowed > 150, "{shadowed} shadowed pixels");
    assert!(disagree <= 10, "{disagree} pixels disagree on the shadow");
}

#[test]
fn depth_noise_grows_with_z_squared_as_the_d435_model_says() {
    let mut scene = Scene::new(0.6);
    scene.refresh();
    let cam = Camera::d435(look_at([0.0, -1.5, 1.2], [0.0, 0.0, 0.0]).unwrap());
    let clean = render::render(&scene, &cam, 0.05);
    let noise = Noise {
        dropout: 0.0,
        grazing_cos: 0.0,
        flying: 0.0,
        shadow: false,
        ..Noise::D435
    };
    let frame = noise.apply(&clean, &cam, &mut ChaCha8Rng::seed_from_u64(7));
    // Normalised residuals: (measured − true) / σ(z) must be standard normal.
    let r: Vec<f64> = frame
        .iter()
        .zip(&clean.depth_m)
        .filter(|&(&d, &z)| d > 0 && z > 0.5 && z < 4.0)
        .map(|(&d, &z)| (d as f64 * cam.depth_unit_m - z) / noise.sigma_m(z, cam.fx))
        .collect();
    assert!(r.len() > 200_000, "{} ground pixels", r.len());
    let mean = r.iter().sum::<f64>() / r.len() as f64;
    let var = r.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / r.len() as f64;
    eprintln!("normalised residuals: mean {mean:.4}, σ {:.4}", var.sqrt());
    assert!(mean.abs() < 0.02, "mean {mean}");
    // Quantisation adds (1 mm)²/12, under 2 % of the variance beyond 1 m.
    assert!((var.sqrt() - 1.0).abs() < 0.03, "σ ratio {}", var.sqrt());
    // Every frame gets its own noise.
    let again = noise.apply(&clean, &cam, &mut ChaCha8Rng::seed_from_u64(8));
    let same = frame.iter().zip(&again).filter(|(a, b)| a == b).count();
    assert!(
        same < frame.len() / 4,
        "{same} of {} pixels equal",
        frame.len()
    );
}

#[test]
fn dropouts_shadows_and_flying_pixels_appear_where_the_model_puts_them() {
    let (scene, _, _) = box_scene();
    let cam = camera();
    let clean = render::render(&scene, &cam, 0.05);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let frame = Noise::D435.apply(&clean, &cam, &mut rng);
    let n = frame.len();
    let zeros = frame.iter().filter(|&&d| d == 0).count();
    let shadowed = clean.shadowed.iter().filter(|&&s| s).count();
    // Shadowed pixels read 0; about 0.5 % of the rest drop out.
    assert!(
        clean
            .shadowed
            .iter()
            .zip(&frame)
            .all(|(&s, &d)| !s || d == 0)
    );
    let dropout = (zeros - shadowed) as f64 / (n - shadowed) as f64;
    assert!((0.003..0.008).contains(&dropout), "dropout {dropout}");
    // Flying pixels only: off the edges the frame is the quantised geometry; on them it
    // lies between the two sides.
    let only_flying = Noise {
        flying: 1.0,
        edge_jump_m: Noise::D435.edge_jump_m,
        ..Noise::NONE
    };
    let frame = only_flying.apply(&clean, &cam, &mut rng);
    let w = cam.width as usize;
    let mut flying = 0;
    for (i, &d) in frame.iter().enumerate() {
        let z = clean.depth_m[i];
        let exact = (z / cam.depth_unit_m).round() as u16;
        if d == exact {
            continue;
        }
        flying += 1;
        let neighbours = [i.wrapping_sub(1), i + 1, i.wrapping_sub(w), i + w];
        let far = neighbours
            .iter()
            .filter_map(|&j| clean.depth_m.get(j))
            .filter(|&&zj| (zj - z).abs() > only_flying.edge_jump_m)
            .fold(z, |a, &b| if (b - z).abs() > (a - z).abs() { b } else { a });
        assert!(far != z, "pixel {i} moved off an edge");
        let (lo, hi) = (z.min(far), z.max(far));
        let m = d as f64 * cam.depth_unit_m;
        assert!(
            m >= lo - 1e-3 && m <= hi + 1e-3,
            "pixel {i}: {m} outside {lo}..{hi}"
        );
    }
    assert!(flying > 100, "{flying} flying pixels");
}

#[test]
fn label_images_round_trip() {
    let (scene, _, _) = box_scene();
    let cam = camera();
    let clean = render::render(&scene, &cam, 0.05);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("labels.png");
    write_labels(&path, cam.width, cam.height, &clean.labels).unwrap();
    let (w, h, labels) = read_labels(&path).unwrap();
    assert_eq!((w, h), (cam.width, cam.height));
    assert_eq!(labels, clean.labels);
}
