//! Frames for the liver perception: the curvilinear probe at a standard plane's target (moved along
//! the skin by up to 1 cm and turned by up to 6 deg about each axis), near one (3 cm, 20 deg: what a
//! policy meets while it searches), around the intercostal search's poses, and anywhere over the
//! right upper abdomen and lower chest (mostly no standard plane), at random instants of the breath and forces; each frame labelled from its
//! truth (plane class, intercostal flag, the segmentation classes of [`seg_class`]). Deterministic for
//! the split, the seeds and the seed.

use nalgebra::{UnitQuaternion, Vector3};
use rand::Rng;
use sono_imaging::bmode::UltrasoundFrame;
use sono_imaging::planes::LiverPlanes;
use sono_imaging::tissue::Label;
use sono_imaging::views::{CURVILINEAR_PROBE, LIVER_VIEW_FORCE_N, SkinPose, ViewSpec};
use sono_policies::liver::{LiverNetConfig, LiverSet, LiverTarget};
use sono_sim::patient::body::PatientBody;
use sono_sim::patient::landmarks::skin_point;
use sono_sim::subject::{Split, Subject};

/// The segmentation class (`sono_policies::liver::SEG_NAMES`) of a tissue label: the organs the
/// abdominal paper segments that our anatomy has; skin, fat, muscle, unnamed soft tissue and the neck's
/// structures are background.
pub fn seg_class(label: Label) -> u8 {
    match label {
        Label::Liver => 1,
        Label::PortalVein => 2,
        Label::HepaticVein => 3,
        Label::InferiorVenaCava => 4,
        Label::Aorta => 5,
        Label::Gallbladder => 6,
        Label::Kidney => 7,
        Label::RibTransverse | Label::RibLongitudinal => 8,
        Label::RibShadow => 9,
        Label::Diaphragm => 10,
        Label::Lung => 11,
        _ => 0,
    }
}

/// How far a view lies from a target: shifts along the skin's x and y (m), turns about the probe's
/// x (the fan), y and z axes (deg), each drawn uniformly within +-.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spread {
    pub shift_m: [f64; 2],
    pub turn_deg: [f64; 3],
}

/// At a standard plane's target (most of these show the plane).
pub const AT_TARGET: Spread = Spread {
    shift_m: [0.01, 0.01],
    turn_deg: [6.0, 6.0, 6.0],
};
/// Near one (most do not: a first measurement put 2 of 80 such frames in a standard plane).
pub const NEAR_TARGET: Spread = Spread {
    shift_m: [0.03, 0.03],
    turn_deg: [20.0, 20.0, 20.0],
};
/// Around plane 7's intercostal target, as the intercostal search and its fan move the probe (over
/// ribs and between them: the intercostal classifier's cases).
pub const INTERCOSTAL_SEARCH: Spread = Spread {
    shift_m: [0.04, 0.03],
    turn_deg: [30.0, 20.0, 30.0],
};
/// Shares of the views at a target, near one and around the intercostal search; the rest lie
/// anywhere over the right upper abdomen and lower chest. (A first set without the intercostal
/// share, 40 / 30 / 0 %, had 6.7 % intercostal frames and a classifier of F1 0.62 for them; 15 % of
/// the views there gave 9.5 %.)
pub const AT_TARGET_SHARE: f64 = 0.3;
pub const NEAR_TARGET_SHARE: f64 = 0.2;
pub const INTERCOSTAL_SEARCH_SHARE: f64 = 0.25;

/// The plane of the intercostal search.
const INTERCOSTAL_PLANE: u8 = 7;

/// A random view (see the module's text); `None` off the skin (draw again).
pub fn random_liver_view(
    subject: &Subject,
    body: &PatientBody,
    planes: &LiverPlanes,
    rng: &mut impl Rng,
) -> Option<ViewSpec> {
    let force_n = rng.random_range(0.5..1.6) * LIVER_VIEW_FORCE_N;
    let draw: f64 = rng.random();
    let around = if draw < AT_TARGET_SHARE {
        Some((rng.random_range(1..=8), AT_TARGET))
    } else if draw < AT_TARGET_SHARE + NEAR_TARGET_SHARE {
        Some((rng.random_range(1..=8), NEAR_TARGET))
    } else if draw < AT_TARGET_SHARE + NEAR_TARGET_SHARE + INTERCOSTAL_SEARCH_SHARE {
        Some((INTERCOSTAL_PLANE, INTERCOSTAL_SEARCH))
    } else {
        None
    };
    if let Some((plane, spread)) = around {
        let t = planes.target(plane)?;
        let p = t.skin.position_m;
        let mut shift = |k: usize| rng.random_range(-spread.shift_m[k]..=spread.shift_m[k]);
        let (dx, dy) = (shift(0), shift(1));
        let skin = skin_point(body, p.x + dx, p.y + dy)?;
        let mut turn = |axis: Vector3<f64>, k: usize| {
            let deg = spread.turn_deg[k];
            UnitQuaternion::from_axis_angle(
                &nalgebra::Unit::new_normalize(axis),
                rng.random_range(-deg..=deg).to_radians(),
            )
        };
        let rotation =
            t.rotation * turn(Vector3::x(), 0) * turn(Vector3::y(), 1) * turn(Vector3::z(), 2);
        return Some(ViewSpec {
            skin,
            rotation,
            force_n,
            probe: CURVILINEAR_PROBE,
        });
    }
    let t = &subject.torso;
    ViewSpec::on_skin(
        body,
        &SkinPose {
            x_m: rng.random_range(t.navel_x_m..t.xiphoid_x_m + 0.08),
            y_m: rng.random_range(-0.05..t.abdomen_half_width_m),
            heading_deg: rng.random_range(-90.0..90.0),
            tilt_deg: rng.random_range(-20.0..20.0),
            fan_deg: rng.random_range(-25.0..25.0),
            force_n,
            probe: CURVILINEAR_PROBE,
        },
    )
}

/// Calls `f` with `per_subject` frames of each subject `split`/`seeds` at random liver views (see the
/// module's text), and `progress` with each subject done.
pub fn for_each_liver_frame(
    split: Split,
    seeds: std::ops::Range<u64>,
    per_subject: usize,
    seed: u64,
    mut f: impl FnMut(&UltrasoundFrame),
    mut progress: impl FnMut(usize),
) -> anyhow::Result<()> {
    use rand::SeedableRng;
    use sono_imaging::anatomy::PatientAnatomy;
    use sono_imaging::torso::TorsoAnatomy;
    let imager = crate::views::ViewImager::new(CURVILINEAR_PROBE)?;
    for (done, subject_seed) in seeds.enumerate() {
        let subject = Subject::generate(split, subject_seed);
        let body = PatientBody::from_subject(&subject);
        let anatomy = PatientAnatomy::new(&subject);
        let planes = LiverPlanes::new(&subject, &body, &TorsoAnatomy::new(&subject));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
            seed ^ subject_seed.wrapping_mul(0x9e37_79b9_7f4a_7c15),
        );
        let mut made = 0;
        while made < per_subject {
            let time_s = rng.random_range(0.0..10.0);
            let scatter_seed = rng.random();
            let Some(spec) = random_liver_view(&subject, &body, &planes, &mut rng) else {
                continue;
            };
            f(&imager
                .render(&anatomy, &body, &spec, time_s, scatter_seed)
                .0);
            made += 1;
        }
        progress(done + 1);
    }
    Ok(())
}

/// `per_subject` frames of each subject `split`/`seeds` at random liver views (see the module's
/// text), downsampled for a network of `config`. `progress` hears each subject done.
pub fn liver_frames(
    split: Split,
    seeds: std::ops::Range<u64>,
    per_subject: usize,
    config: &LiverNetConfig,
    seed: u64,
    progress: impl FnMut(usize),
) -> anyhow::Result<LiverSet> {
    let class_of: Vec<u8> = Label::ALL.iter().map(|&l| seg_class(l)).collect();
    let mut set = LiverSet::new(config.input_px, config.seg_side());
    for_each_liver_frame(
        split,
        seeds,
        per_subject,
        seed,
        |frame| {
            let classes: Vec<u8> = frame
                .labels
                .iter()
                .map(|&l| class_of.get(usize::from(l)).copied().unwrap_or(0))
                .collect();
            set.push(
                &frame.pixels,
                &classes,
                frame.width,
                frame.height,
                LiverTarget {
                    plane: frame.truth.liver_plane,
                    intercostal: frame.truth.intercostal,
                },
            );
        },
        progress,
    )?;
    Ok(set)
}

#[cfg(test)]
mod tests {
    use super::*;
    use sono_policies::liver::SEG_NAMES;

    /// The shipped perception on validation subjects, at each plane's target (the frames whose truth
    /// shows that plane): the plane read, and the liver's share of the image.
    #[test]
    fn the_shipped_perception_reads_the_planes_at_their_targets() {
        let perception = sono_policies::liver::LiverPerception::shipped().unwrap();
        let (mut shown, mut right) = (0, 0);
        let mut liver_error = 0.0;
        for seed in 0..3 {
            let subject = Subject::generate(Split::Val, seed);
            let body = PatientBody::from_subject(&subject);
            for plane in 1..=8u8 {
                let name = format!("liver-plane-{plane}");
                let spec = sono_imaging::views::named_view(&subject, &body, &name).unwrap();
                let frame = crate::views::render_view(&subject, &spec, seed).unwrap();
                if frame.truth.liver_plane != plane {
                    continue;
                }
                shown += 1;
                let reading = perception.read(&frame.pixels, frame.width, frame.height);
                right += usize::from(reading.plane() == plane);
                let liver = frame
                    .labels
                    .iter()
                    .filter(|&&l| l == Label::Liver as u8)
                    .count() as f64
                    / frame.labels.len() as f64;
                liver_error += (reading.seg_shares()[1] - liver).abs();
            }
        }
        let liver_error = liver_error / shown.max(1) as f64;
        eprintln!("{right} of {shown} planes read; liver share off by {liver_error:.3} on average");
        assert!(shown >= 18, "only {shown} target frames show their plane");
        assert!(4 * right >= 3 * shown, "{right} of {shown} planes read");
        assert!(liver_error < 0.08, "liver share off by {liver_error}");
    }

    #[test]
    fn every_segmentation_class_has_a_tissue() {
        for (c, name) in SEG_NAMES.iter().enumerate() {
            assert!(
                Label::ALL.iter().any(|&l| usize::from(seg_class(l)) == c),
                "no tissue label is {name}"
            );
        }
    }

    /// How the labels of a small set spread (printed: a measurement for the design, not a bound
    /// beyond what any useful set needs).
    #[test]
    fn frames_near_the_targets_show_standard_planes_and_the_labels_repeat_for_a_seed() {
        let config = LiverNetConfig::new();
        let a = liver_frames(Split::Train, 0..2, 40, &config, 3, |_| {}).unwrap();
        let b = liver_frames(Split::Train, 0..2, 40, &config, 3, |_| {}).unwrap();
        assert_eq!(a, b);
        let mut per_class = [0usize; sono_policies::liver::PLANE_CLASSES];
        for t in &a.targets {
            per_class[t.plane as usize] += 1;
        }
        let intercostal = a.targets.iter().filter(|t| t.intercostal).count();
        let liver = (0..a.len()).filter(|&i| a.seg_of(i).contains(&1)).count();
        eprintln!(
            "plane classes {per_class:?}, intercostal {intercostal}, liver in {liver} of {}",
            a.len()
        );
        assert!(
            per_class[1..].iter().sum::<usize>() > 0,
            "no standard plane at all"
        );
        assert!(liver > a.len() / 2);
    }
}
