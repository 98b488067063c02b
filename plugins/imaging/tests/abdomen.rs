//! The abdominal anatomy seen through the curvilinear probe: each liver standard plane's target pose
//! shows that plane on subjects of every split, poses away from them are non-standard, rib shadows are
//! darker than intercostal windows, the intercostal flag follows the probe, and breathing moves the liver
//! caudally by the subject's excursion.

use nalgebra::{UnitQuaternion, Vector3};
use sono_imaging::anatomy::PatientAnatomy;
use sono_imaging::bmode::{BmodeRenderer, ImagingConfig, ProbeView, UltrasoundFrame};
use sono_imaging::planes::aimed;
use sono_imaging::speckle::ScatterField;
use sono_imaging::tissue::Label;
use sono_imaging::views::{LIVER_VIEW_FORCE_N, StaticView, ViewSpec, named_view, press_onto_skin};
use sono_sim::patient::body::PatientBody;
use sono_sim::patient::landmarks::skin_point;
use sono_sim::probe::{FaceElement, ProbeSpec};
use sono_sim::subject::{Split, Subject};

fn convex() -> (ProbeSpec, Vec<FaceElement>) {
    let p = ProbeSpec::load(&sono_sim::assets::probe("curvilinear_c5_2")).unwrap();
    let face = p.face_elements();
    (p, face)
}

fn render(anatomy: &PatientAnatomy, v: &StaticView, time_s: f64) -> UltrasoundFrame {
    let (probe, face) = convex();
    BmodeRenderer::new(ImagingConfig::for_probe(&probe)).render(
        anatomy,
        &ScatterField { seed: 3 },
        &ProbeView {
            world_from_probe: &v.world_from_probe,
            face: &face,
            contact: &v.contact,
            time_s,
            pressing_force_n: v.pressing_force_n,
        },
    )
}

fn subjects() -> Vec<Subject> {
    let mut out = vec![Subject::load(&sono_sim::assets::subject("default")).unwrap()];
    for split in [Split::Train, Split::Val, Split::Unseen] {
        for seed in 0..10 {
            out.push(Subject::generate(split, seed));
        }
    }
    out
}

#[test]
fn each_plane_target_shows_its_plane_on_subjects_of_every_split() {
    let (_, face) = convex();
    let mut hits = 0;
    let mut total = 0;
    let mut misses = Vec::new();
    for subject in subjects() {
        let body = PatientBody::from_subject(&subject);
        let anatomy = PatientAnatomy::new(&subject);
        for plane in 1..=8u8 {
            let spec = named_view(&subject, &body, &format!("liver-plane-{plane}")).unwrap();
            let v = spec.place(&face, &body);
            let f = render(&anatomy, &v, 0.0);
            total += 1;
            if f.truth.liver_plane == plane {
                hits += 1;
            } else {
                misses.push(format!(
                    "{} plane {plane}: class {} coupled {:.2} visible {:?}",
                    subject.id, f.truth.liver_plane, f.truth.coupled_fraction, f.truth.visible
                ));
            }
        }
    }
    eprintln!("{hits}/{total} plane targets classified as their plane");
    for m in &misses {
        eprintln!("  {m}");
    }
    assert!(hits as f64 >= 0.95 * total as f64, "{hits}/{total}");
}

fn default_subject() -> Subject {
    Subject::load(&sono_sim::assets::subject("default")).unwrap()
}

/// The probe of a view turned about its beam by `deg`, pressed again.
fn turned(spec: &ViewSpec, body: &PatientBody, deg: f64) -> StaticView {
    let (_, face) = convex();
    let rotation =
        spec.rotation * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), deg.to_radians());
    press_onto_skin(&face, body, &spec.skin, rotation, LIVER_VIEW_FORCE_N)
}

#[test]
fn poses_away_from_the_targets_are_non_standard() {
    let subject = default_subject();
    let body = PatientBody::from_subject(&subject);
    let anatomy = PatientAnatomy::new(&subject);
    let (_, face) = convex();
    for plane in 1..=8u8 {
        let spec = named_view(&subject, &body, &format!("liver-plane-{plane}")).unwrap();
        // Turned 60 degrees the probe may well show another plane (plane 2 turned toward the costal
        // margin is plane 5), never its own.
        let f = render(&anatomy, &turned(&spec, &body, 60.0), 0.0);
        assert_ne!(f.truth.liver_plane, plane, "plane {plane} turned 60 deg");
    }
    // The lower abdomen, below the liver.
    let skin = skin_point(&body, subject.torso.navel_x_m - 0.05, 0.05).unwrap();
    let v = press_onto_skin(
        &face,
        &body,
        &skin,
        skin.probe_orientation(&Vector3::y()),
        LIVER_VIEW_FORCE_N,
    );
    let f = render(&anatomy, &v, 0.0);
    assert_eq!(f.truth.liver_plane, 0);
    assert!(
        !f.truth.visible.contains(&Label::Liver),
        "{:?}",
        f.truth.visible
    );
}

/// Mean grey of the pixels carrying `label` in rows `rows`.
fn mean_grey(f: &UltrasoundFrame, label: Label, rows: std::ops::Range<usize>) -> (f64, usize) {
    let (mut sum, mut n) = (0.0, 0usize);
    for v in rows {
        for u in 0..f.width {
            let i = v * f.width + u;
            if f.labels[i] == label as u8 {
                sum += f64::from(f.pixels[i]);
                n += 1;
            }
        }
    }
    (sum / n.max(1) as f64, n)
}

#[test]
fn rib_shadows_are_darker_than_intercostal_windows() {
    let subject = default_subject();
    let body = PatientBody::from_subject(&subject);
    let anatomy = PatientAnatomy::new(&subject);
    // The intercostal view turned across the ribs: the fan crosses several ribs.
    let spec = named_view(&subject, &body, "liver-plane-7").unwrap();
    let f = render(&anatomy, &turned(&spec, &body, 90.0), 0.0);
    let rows = 40..150;
    let (shadow, n_shadow) = mean_grey(&f, Label::RibShadow, rows.clone());
    let (window, n_window) = mean_grey(&f, Label::Liver, rows);
    eprintln!("rib shadow {shadow:.1} ({n_shadow} px), liver window {window:.1} ({n_window} px)");
    assert!(n_shadow > 500 && n_window > 500, "{n_shadow} {n_window}");
    assert!(
        shadow < 0.3 * window,
        "shadow {shadow:.1} vs window {window:.1}"
    );
    assert!(!f.truth.intercostal);
}

#[test]
fn the_intercostal_flag_follows_the_probe() {
    let subject = default_subject();
    let body = PatientBody::from_subject(&subject);
    let anatomy = PatientAnatomy::new(&subject);
    let (_, face) = convex();
    let spec = named_view(&subject, &body, "liver-plane-7").unwrap();
    let between = render(&anatomy, &spec.place(&face, &body), 0.0);
    assert!(between.truth.intercostal);
    let across = render(&anatomy, &turned(&spec, &body, 90.0), 0.0);
    assert!(!across.truth.intercostal);
    // Half a rib pitch across the ribs puts the face centre on a rib.
    let pitch = anatomy.torso.rib_pitch_m;
    let rib = anatomy.torso.rib_direction(spec.skin.position_m.y);
    let across_ribs = Vector3::new(-rib.y, rib.x, 0.0) * pitch / 2.0;
    let p = spec.skin.position_m + across_ribs;
    let skin = skin_point(&body, p.x, p.y).unwrap();
    let v = press_onto_skin(&face, &body, &skin, spec.rotation, LIVER_VIEW_FORCE_N);
    let on_rib = render(&anatomy, &v, 0.0);
    assert!(!on_rib.truth.intercostal);
}

#[test]
fn breathing_moves_the_organs_caudally_by_the_subject_excursion() {
    let subject = default_subject();
    let body = PatientBody::from_subject(&subject);
    let anatomy = PatientAnatomy::new(&subject);
    let (_, face) = convex();
    // A sagittal view aimed through the gallbladder, array toward the head (+u is cranial).
    let gb = anatomy
        .torso
        .organ_point(&anatomy.torso.gallbladder.centre)
        .unwrap();
    let skin = skin_point(&body, gb.x, gb.y).unwrap();
    let v = press_onto_skin(
        &face,
        &body,
        &skin,
        aimed(&skin, &gb, Vector3::x()),
        LIVER_VIEW_FORCE_N,
    );
    let centroid_u = |f: &UltrasoundFrame| {
        let (mut s, mut n) = (0.0, 0.0);
        for (i, l) in f.labels.iter().enumerate() {
            if *l == Label::Gallbladder as u8 {
                s += (i % f.width) as f64 + 0.5;
                n += 1.0;
            }
        }
        assert!(n > 100.0, "gallbladder in view");
        s / n
    };
    let period_s = 60.0 / subject.breathing.rate_per_min;
    let exhale = render(&anatomy, &v, 0.0);
    let inhale = render(&anatomy, &v, period_s / 2.0);
    let shift_mm = (centroid_u(&exhale) - centroid_u(&inhale)) / exhale.truth.px_per_mm[0];
    eprintln!(
        "gallbladder moved {shift_mm:.1} mm caudally (subject: {} mm)",
        subject.breathing.liver_shift_mm
    );
    assert!(
        (shift_mm - subject.breathing.liver_shift_mm).abs()
            < 0.15 * subject.breathing.liver_shift_mm,
        "{shift_mm:.1} mm"
    );
}

#[test]
fn the_sector_is_black_outside_the_fan_and_liver_views_are_deterministic() {
    let subject = default_subject();
    let body = PatientBody::from_subject(&subject);
    let anatomy = PatientAnatomy::new(&subject);
    let (_, face) = convex();
    let v = named_view(&subject, &body, "liver-plane-4")
        .unwrap()
        .place(&face, &body);
    let a = render(&anatomy, &v, 0.0);
    let b = render(&anatomy, &v, 0.0);
    assert_eq!(a, b);
    // Top corners lie outside a 75 degree fan and below-depth rows outside the image.
    for (u, v) in [
        (0, 0),
        (a.width - 1, 0),
        (0, a.height - 1),
        (a.width / 2, a.height - 1),
    ] {
        assert_eq!(a.pixels[v * a.width + u], 0, "({u}, {v})");
        assert_eq!(a.labels[v * a.width + u], Label::Background as u8);
    }
    let inside = a.pixels[(a.height / 3) * a.width + a.width / 2];
    assert!(inside > 0);
    // Square pixels for the sector.
    assert!((a.truth.px_per_mm[0] - a.truth.px_per_mm[1]).abs() < 1e-12);
}
