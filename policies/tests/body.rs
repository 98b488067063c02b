//! The body-keypoint detector on synthetic frames (no simulation): four coloured dots on a noisy body
//! with a depth step, the keypoints where the dots are. Small enough to train in seconds.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sono_policies::body::{
    BODY_MODEL, BodyDetector, BodyKeypointConfig, BodySet, BodyTarget, BodyTraining, KEYPOINTS,
};
use sono_policies::manifest::{DataSummary, Manifest};
use sono_policies::train::{TrainSettings, train_supervised};

const W: usize = 48;
const H: usize = 32;

fn config() -> BodyKeypointConfig {
    BodyKeypointConfig::new()
        .with_width_px(W)
        .with_height_px(H)
        .with_base_channels(8)
        .with_stages(2)
}

/// Keypoint `k`'s colour.
const COLOURS: [[u8; 3]; KEYPOINTS] = [[250, 40, 40], [40, 250, 40], [40, 40, 250], [250, 250, 40]];

/// `n` frames: each keypoint a 3 x 3 dot of its colour at a random place (the fourth sometimes off
/// the body, then not visible).
fn synthetic(n: usize, seed: u64) -> BodySet {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut set = BodySet::new(W, H);
    for _ in 0..n {
        let mut rgb: Vec<u8> = (0..W * H * 3).map(|_| rng.random_range(90..160)).collect();
        let depth: Vec<f32> = (0..W * H)
            .map(|i| {
                if i % W < 4 {
                    f32::NAN
                } else {
                    1.0 + 0.05 * rng.random::<f32>()
                }
            })
            .collect();
        let mut target = BodyTarget {
            pixel: [[0.0; 2]; KEYPOINTS],
            visible: [true; KEYPOINTS],
        };
        for (k, colour) in COLOURS.iter().enumerate() {
            let (u, v) = (rng.random_range(6..W - 6), rng.random_range(4..H - 4));
            target.pixel[k] = [u as f32 + 0.5, v as f32 + 0.5];
            if k == 3 && rng.random_bool(0.2) {
                target.visible[k] = false;
                continue;
            }
            for dv in 0..3 {
                for du in 0..3 {
                    let i = 3 * ((v + dv - 1) * W + u + du - 1);
                    rgb[i..i + 3].copy_from_slice(colour);
                }
            }
        }
        set.push(&rgb, &depth, target);
    }
    set
}

#[test]
fn a_tiny_training_run_finds_the_marks_and_the_shipped_files_load() {
    let (train, val) = (synthetic(256, 1), synthetic(64, 2));
    let dir = tempfile::tempdir().unwrap();
    let settings = TrainSettings {
        epochs: 16,
        batch: 32,
        learning_rate: 3e-3,
        weight_decay: 1e-4,
        seed: 3,
    };
    let out =
        train_supervised::<BodyTraining>(&config(), &train, &val, &settings, dir.path(), |_| {})
            .unwrap();
    let first = &out.log[0].validation;
    let best = &out.best;
    assert!(
        best.loss < 0.5 * first.loss,
        "validation loss {} -> {}",
        first.loss,
        best.loss
    );
    // Chance (the image's centre for every dot) is about 14 px off on this frame.
    eprintln!(
        "pixel errors {:?} (first epoch {:?})",
        best.pixel_error_mean, first.pixel_error_mean
    );
    for (k, e) in best.pixel_error_mean.iter().enumerate() {
        assert!(*e < 6.0, "keypoint {k}: {e} px");
    }
    // The best weights, with a manifest, load as the run-time detector and find a frame's dots.
    let weights = dir.path().join(format!("{BODY_MODEL}.bpk"));
    std::fs::copy(&out.weights, &weights).unwrap();
    Manifest {
        data: DataSummary {
            description: "synthetic dots".into(),
            hash: "0".into(),
            train_frames: train.len(),
            validation_frames: val.len(),
        },
        seed: 3,
        epoch: out.best_epoch,
        epochs_run: out.log.len(),
        validation: serde_json::to_value(best).unwrap(),
        ..Manifest::untrained(BODY_MODEL, serde_json::to_value(config()).unwrap())
    }
    .save(&Manifest::path_for(&weights))
    .unwrap();
    let detector = BodyDetector::load(&weights).unwrap();
    let probe = synthetic(1, 9);
    let rgb: Vec<u8> = (0..W * H * 3)
        .map(|i| {
            let (p, c) = (i / 3, i % 3);
            let x = probe.inputs[c * W * H + p];
            (x * 255.0).round() as u8
        })
        .collect();
    let depth = vec![1.0f32; W * H];
    let found = detector.detect(&rgb, &depth, W, H).unwrap();
    let t = &probe.targets[0];
    let err =
        (found[0][0] - f64::from(t.pixel[0][0])).hypot(found[0][1] - f64::from(t.pixel[0][1]));
    assert!(err < 8.0, "the red dot found {err} px off");
    // A frame of another size is refused, naming both sizes.
    let e = detector
        .detect(&rgb[..W * 3], &depth[..W], W, 1)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(&format!("{W} x 1")) && e.contains(&format!("{W} x {H}")),
        "{e}"
    );
    // Weights of another model are refused by name.
    std::fs::write(&weights, b"not weights").unwrap();
    let e = BodyDetector::load(&weights).unwrap_err().to_string();
    assert!(e.contains(&weights.display().to_string()), "{e}");
}
