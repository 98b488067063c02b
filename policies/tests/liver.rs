//! The liver perception on synthetic frames (no simulation): the plane class is where a bright bar
//! lies, the intercostal flag a dark stripe, and the segmentation their pixels. Small enough to train
//! in seconds.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sono_policies::liver::{
    LIVER_MODEL, LiverNetConfig, LiverPerception, LiverSet, LiverTarget, LiverTraining,
    PLANE_CLASSES,
};
use sono_policies::manifest::{DataSummary, Manifest};
use sono_policies::train::{TrainSettings, train_supervised};

const PX: usize = 32;
/// The bar's and the stripe's segmentation classes (liver, rib shadow).
const BAR: u8 = 1;
const STRIPE: u8 = 9;

fn config() -> LiverNetConfig {
    LiverNetConfig::new()
        .with_input_px(PX)
        .with_base_channels(8)
        .with_decoder_channels(8)
        .with_feature_dim(32)
}

/// One frame of plane class `plane` (a bright 3-row bar at rows 3 * plane, none for class 0) with a
/// dark stripe down the left when `intercostal`: grey pixels and segmentation classes.
fn frame(plane: u8, intercostal: bool, rng: &mut ChaCha8Rng) -> (Vec<u8>, Vec<u8>) {
    let mut pixels: Vec<u8> = (0..PX * PX).map(|_| rng.random_range(80..140)).collect();
    let mut classes = vec![0u8; PX * PX];
    for v in 0..PX {
        for u in 0..PX {
            let i = v * PX + u;
            if plane > 0 && (3 * plane as usize..3 * plane as usize + 3).contains(&v) && u >= 8 {
                pixels[i] = 240;
                classes[i] = BAR;
            } else if intercostal && (2..6).contains(&u) {
                pixels[i] = 10;
                classes[i] = STRIPE;
            }
        }
    }
    (pixels, classes)
}

fn synthetic(n: usize, seed: u64) -> LiverSet {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let config = config();
    let mut set = LiverSet::new(config.input_px, config.seg_side());
    for _ in 0..n {
        let target = LiverTarget {
            plane: rng.random_range(0..PLANE_CLASSES as u8),
            intercostal: rng.random_bool(0.5),
        };
        let (pixels, classes) = frame(target.plane, target.intercostal, &mut rng);
        set.push(&pixels, &classes, PX, PX, target);
    }
    set
}

#[test]
fn a_tiny_training_run_reads_planes_stripes_and_their_pixels_and_the_files_load() {
    let (train, val) = (synthetic(384, 1), synthetic(96, 2));
    let dir = tempfile::tempdir().unwrap();
    let settings = TrainSettings {
        epochs: 12,
        batch: 32,
        learning_rate: 3e-3,
        weight_decay: 1e-4,
        seed: 3,
    };
    let out =
        train_supervised::<LiverTraining>(&config(), &train, &val, &settings, dir.path(), |_| {})
            .unwrap();
    let (first, best) = (&out.log[0].validation, &out.best);
    eprintln!("first epoch {first:?}\nbest {best:?}");
    // Chance: 1/9 of the planes, half the stripes; the background alone gives an mIoU near 0.3.
    assert!(best.plane_accuracy > 0.8, "{best:?}");
    assert!(best.intercostal_accuracy > 0.9, "{best:?}");
    assert!(best.seg_miou > 0.6, "{best:?}");
    assert!(best.loss < 0.5 * first.loss, "{first:?} -> {best:?}");

    // The set's file round-trips; a cut one is refused by name.
    let cache = dir.path().join("frames.bin");
    val.save(&cache).unwrap();
    assert_eq!(LiverSet::load(&cache).unwrap(), val);
    let bytes = std::fs::read(&cache).unwrap();
    std::fs::write(&cache, &bytes[..bytes.len() - 10]).unwrap();
    let e = LiverSet::load(&cache).unwrap_err().to_string();
    assert!(e.contains("frames.bin") && e.contains("bytes"), "{e}");

    // The best weights, with a manifest, load as the run-time perception and read a frame.
    let weights = dir.path().join(format!("{LIVER_MODEL}.bpk"));
    std::fs::copy(&out.weights, &weights).unwrap();
    Manifest {
        data: DataSummary {
            description: "synthetic bars".into(),
            hash: "0".into(),
            train_frames: train.len(),
            validation_frames: val.len(),
        },
        seed: 3,
        epoch: out.best_epoch,
        epochs_run: out.log.len(),
        validation: serde_json::to_value(best).unwrap(),
        ..Manifest::untrained(LIVER_MODEL, serde_json::to_value(config()).unwrap())
    }
    .save(&Manifest::path_for(&weights))
    .unwrap();
    let perception = LiverPerception::load(&weights).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let (pixels, _) = frame(5, true, &mut rng);
    let reading = perception.read(&pixels, PX, PX);
    assert_eq!(reading.plane(), 5, "{reading:?}");
    assert!(reading.intercostal(), "{reading:?}");
    let shares = reading.seg_shares();
    // The bar covers 3 x 24 of 32 x 32 pixels, the stripe 4 x 32.
    assert!(
        (shares[BAR as usize] - 72.0 / 1024.0).abs() < 0.03,
        "{shares:?}"
    );
    assert!(
        (shares[STRIPE as usize] - 128.0 / 1024.0).abs() < 0.03,
        "{shares:?}"
    );
    assert_eq!(reading.features.len(), 32);

    // Bad weights are refused by name.
    std::fs::write(&weights, b"not weights").unwrap();
    let e = LiverPerception::load(&weights).unwrap_err().to_string();
    assert!(e.contains(&weights.display().to_string()), "{e}");
}
