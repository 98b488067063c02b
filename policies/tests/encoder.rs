//! The learning stack on synthetic frames (no simulation): a dark disc on speckle-like noise where the
//! artery is, a second disc where the bifurcation is visible. Small enough to train in seconds.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sono_policies::PolicyError;
use sono_policies::encoder::{LandmarkEncoderConfig, LandmarkSet, LandmarkTarget, downsample};
use sono_policies::manifest::{DataSummary, Manifest};
use sono_policies::train::{ENCODER_MODEL, TrainSettings, load_encoder, train_encoder};

const PX: usize = 32;

fn config() -> LandmarkEncoderConfig {
    LandmarkEncoderConfig::new()
        .with_input_px(PX)
        .with_base_channels(8)
        .with_stages(3)
}

/// `n` frames of `PX` square.
fn synthetic(n: usize, seed: u64) -> LandmarkSet {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut set = LandmarkSet::new(PX);
    for _ in 0..n {
        let present = rng.random_bool(0.7);
        let two = present && rng.random_bool(0.4);
        let (cx, cy) = (rng.random_range(6.0..26.0), rng.random_range(6.0..26.0));
        let (bx, by) = (PX as f64 - cx, cy);
        let mut img = vec![0u8; PX * PX];
        for v in 0..PX {
            for u in 0..PX {
                let (x, y) = (u as f64 + 0.5, v as f64 + 0.5);
                let inside = |ox: f64, oy: f64| (x - ox).powi(2) + (y - oy).powi(2) < 16.0;
                let dark = (present && inside(cx, cy)) || (two && inside(bx, by));
                img[v * PX + u] = if dark {
                    rng.random_range(0..20)
                } else {
                    rng.random_range(60..200)
                };
            }
        }
        set.push(
            &img,
            PX,
            PX,
            LandmarkTarget {
                artery_present: present,
                lateral_share: (cx / PX as f64) as f32,
                depth_share: (cy / PX as f64) as f32,
                bifurcation_visible: two,
            },
        );
    }
    set
}

fn settings(epochs: usize) -> TrainSettings {
    TrainSettings {
        epochs,
        batch: 32,
        learning_rate: 3e-3,
        weight_decay: 1e-4,
        seed: 7,
    }
}

#[test]
fn a_tiny_training_run_lowers_the_loss_and_learns_the_landmarks() {
    let (train, val) = (synthetic(384, 1), synthetic(128, 2));
    let dir = tempfile::tempdir().unwrap();
    let out = train_encoder(&config(), &train, &val, &settings(6), dir.path(), |_| {}).unwrap();
    let first = &out.log[0];
    let best = &out.log[out.best_epoch];
    eprintln!(
        "validation loss {:.3} -> {:.3}; presence {:.2}, lateral error {:.3} of the width, bifurcation F1 {:.2}",
        first.validation.loss,
        best.validation.loss,
        best.validation.presence_accuracy,
        best.validation.lateral_error_mean,
        best.validation.bifurcation_f1
    );
    assert!(best.validation.loss < 0.6 * first.validation.loss);
    assert!(out.log.last().unwrap().train_loss < first.train_loss);
    // Far better than chance (0.7 by always saying "present"; a lateral guess at the centre is off by
    // about 0.16 of the width).
    assert!(best.validation.presence_accuracy > 0.9);
    assert!(best.validation.lateral_error_mean < 0.08);
    // The loss curves are written, one row per epoch.
    let csv = std::fs::read_to_string(dir.path().join("loss.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 6);
}

#[test]
fn a_resumed_run_is_the_run_without_the_break() {
    let (train, val) = (synthetic(96, 3), synthetic(32, 4));
    let straight = tempfile::tempdir().unwrap();
    let whole = train_encoder(
        &config(),
        &train,
        &val,
        &settings(3),
        straight.path(),
        |_| {},
    )
    .unwrap();
    let broken = tempfile::tempdir().unwrap();
    let part = train_encoder(&config(), &train, &val, &settings(2), broken.path(), |_| {});
    assert_eq!(part.unwrap().epochs_run_now, 2);
    // The same run asked for three epochs goes on from the checkpoint: one more epoch.
    let rest = train_encoder(&config(), &train, &val, &settings(3), broken.path(), |_| {}).unwrap();
    assert_eq!(rest.epochs_run_now, 1);
    let losses =
        |log: &[sono_policies::train::EpochLog<sono_policies::encoder::EncoderMetrics>]| {
            log.iter()
                .map(|e| (e.train_loss, e.validation.loss))
                .collect::<Vec<_>>()
        };
    assert_eq!(losses(&whole.log), losses(&rest.log));
    // The same weights (the files also hold each parameter's run-specific id): the same outputs.
    let device = sono_policies::cpu(0);
    let outputs = |weights: &std::path::Path| {
        use burn::module::Module;
        let model = config().init(&device).try_load_file(weights).unwrap();
        model.landmarks(val.images(&(0..val.len()).collect::<Vec<_>>(), &device))
    };
    assert_eq!(outputs(&whole.weights), outputs(&rest.weights));
    // Another seed is another run: refused in the same directory.
    let other = TrainSettings {
        seed: 8,
        ..settings(3)
    };
    let err = train_encoder(&config(), &train, &val, &other, broken.path(), |_| {}).unwrap_err();
    assert!(matches!(err, PolicyError::Checkpoint { .. }), "{err}");
    assert!(err.to_string().contains("checkpoint.json"), "{err}");
}

#[test]
fn bad_weights_files_give_errors_that_name_them() {
    let (train, val) = (synthetic(64, 5), synthetic(32, 6));
    let dir = tempfile::tempdir().unwrap();
    let out = train_encoder(&config(), &train, &val, &settings(1), dir.path(), |_| {}).unwrap();
    let weights = dir.path().join("encoder.bpk");
    std::fs::copy(&out.weights, &weights).unwrap();
    let manifest = Manifest {
        data: DataSummary {
            description: "synthetic".into(),
            hash: "0".into(),
            train_frames: 64,
            validation_frames: 32,
        },
        seed: 7,
        epochs_run: 1,
        ..Manifest::untrained(ENCODER_MODEL, serde_json::to_value(config()).unwrap())
    };
    let manifest_path = Manifest::path_for(&weights);
    manifest.save(&manifest_path).unwrap();
    let device = sono_policies::cpu(0);
    load_encoder(&weights, &device).expect("the weights load through their manifest");

    // A corrupt file, a truncated one, another model's manifest, a config that does not fit.
    let good = std::fs::read(&weights).unwrap();
    std::fs::write(&weights, b"not weights").unwrap();
    let err = load_encoder(&weights, &device).unwrap_err();
    assert!(
        matches!(err, PolicyError::Weights { .. }) && err.to_string().contains("encoder.bpk"),
        "{err}"
    );
    std::fs::write(&weights, &good[..good.len() / 2]).unwrap();
    let err = load_encoder(&weights, &device).unwrap_err();
    assert!(matches!(err, PolicyError::Weights { .. }), "{err}");
    std::fs::write(&weights, &good).unwrap();
    Manifest {
        model: "ultradp".into(),
        ..manifest.clone()
    }
    .save(&manifest_path)
    .unwrap();
    let err = load_encoder(&weights, &device).unwrap_err();
    assert!(
        matches!(err, PolicyError::Manifest { .. }) && err.to_string().contains("encoder.json"),
        "{err}"
    );
    Manifest {
        config: serde_json::to_value(config().with_base_channels(16)).unwrap(),
        ..manifest
    }
    .save(&manifest_path)
    .unwrap();
    let err = load_encoder(&weights, &device).unwrap_err();
    assert!(matches!(err, PolicyError::Weights { .. }), "{err}");
    std::fs::remove_file(&manifest_path).unwrap();
    let err = load_encoder(&weights, &device).unwrap_err();
    assert!(matches!(err, PolicyError::Manifest { .. }), "{err}");
}

#[test]
fn downsampling_averages_blocks() {
    let img: Vec<u8> = (0..16).map(|i| (i * 10) as u8).collect();
    // 4 x 4 -> 2 x 2: each output the rounded mean of a 2 x 2 block.
    assert_eq!(downsample(&img, 4, 4, 2), vec![25, 45, 105, 125]);
}
