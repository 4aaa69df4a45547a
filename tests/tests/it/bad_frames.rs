//! A publisher that sends every kind of bad frame: each is rejected with its reason, counted,
//! and good frames keep flowing.

use std::time::Duration;

use stiction_client::FramePublisher;
use stiction_shared::{FrameDefect, FrameHeader, Intrinsics, PROTOCOL_VERSION, Pose};
use stiction_tests::Daemon;

const W: u32 = 32;
const H: u32 = 24;

fn good(sequence: u64) -> FrameHeader {
    FrameHeader::new(
        sequence,
        W,
        H,
        0.001,
        Intrinsics::pinhole(30.0, 30.0, 16.0, 12.0),
        Some(Pose::IDENTITY),
    )
}

#[test]
fn every_bad_frame_is_rejected_by_reason_and_good_frames_keep_flowing() {
    let daemon = Daemon::start("bad", "");
    let mut publisher = FramePublisher::new(&daemon.names, None, (W * H) as usize).unwrap();
    let depth = vec![1500u16; (W * H) as usize];
    let short = vec![1500u16; (W * H) as usize - 1];

    let mut bad_version = good(0);
    bad_version.protocol_version = PROTOCOL_VERSION + 1;
    let mut bad_intrinsics = good(0);
    bad_intrinsics.intrinsics.fx = f32::NAN;
    let mut bad_scale = good(0);
    bad_scale.depth_scale_m = 0.0;
    let mut bad_pose = good(0);
    bad_pose.world_from_camera.rotation_xyzw = [0.5, 0.0, 0.0, 0.5];
    let bad: Vec<(&str, FrameHeader, &[u16])> = vec![
        ("protocol_version", bad_version, &depth),
        ("payload_size", good(0), &short),
        ("intrinsics", bad_intrinsics, &depth),
        ("depth_scale", bad_scale, &depth),
        ("pose", bad_pose, &depth),
        ("sequence", good(0), &depth), // repeats the previous good frame's number
    ];

    // Each frame taken in before the next is sent: on a loaded machine the daemon's intake
    // can fall behind, and its subscriber keeps only the newest samples.
    let (mut sequence, mut sent) = (0, 0u64);
    let taken_in = |sent: u64| {
        daemon.status_when(Duration::from_secs(10), |s| s.frames_received >= sent);
    };
    for (reason, mut header, payload) in bad {
        sequence += 1;
        publisher.publish(good(sequence), &depth).unwrap();
        sent += 1;
        taken_in(sent);
        header.sequence = if reason == "sequence" {
            sequence
        } else {
            sequence + 1
        };
        if reason != "sequence" {
            sequence += 1;
        }
        publisher.publish_unchecked(header, payload).unwrap();
        sent += 1;
        taken_in(sent);
    }
    sequence += 1;
    publisher.publish(good(sequence), &depth).unwrap();

    let status = daemon.status_when(Duration::from_secs(5), |s| {
        s.last_frame
            .as_ref()
            .is_some_and(|f| f.sequence == sequence)
    });
    for reason in FrameDefect::REASONS {
        assert_eq!(
            status.rejected(reason),
            1,
            "{reason}: {:?}",
            status.frames_rejected
        );
    }
    // 7 good frames, 6 bad; none lost: the rejected frames' numbers are no gap.
    assert_eq!(status.frames_received, 13, "{status:?}");
    assert_eq!(status.frames_accepted, 7, "{status:?}");
    assert_eq!(status.frames_dropped, 0, "{status:?}");
    assert_eq!(status.last_frame.unwrap().sequence, sequence);
}
