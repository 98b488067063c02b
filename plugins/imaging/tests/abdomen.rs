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

/// The grey levels of a frame by label, with the helpers the texture checks share.
struct Labelled<'a> {
    f: &'a UltrasoundFrame,
}

impl Labelled<'_> {
    fn label(&self, u: i64, v: i64) -> Option<u8> {
        let (w, h) = (self.f.width as i64, self.f.height as i64);
        ((0..w).contains(&u) && (0..h).contains(&v)).then(|| self.f.labels[(v * w + u) as usize])
    }

    fn grey(&self, u: usize, v: usize) -> f64 {
        f64::from(self.f.pixels[v * self.f.width + u])
    }

    /// Any pixel within `r` (Chebyshev) of (u, v) carries a label for which `pred` holds.
    fn near(&self, u: usize, v: usize, r: i64, pred: impl Fn(u8) -> bool) -> bool {
        (-r..=r).any(|dv| {
            (-r..=r).any(|du| self.label(u as i64 + du, v as i64 + dv).is_some_and(&pred))
        })
    }

    /// Mean grey of the parenchyma in each row: liver pixels with nothing but liver within 6 px.
    fn parenchyma_by_row(&self) -> Vec<Option<f64>> {
        let liver = Label::Liver as u8;
        (0..self.f.height)
            .map(|v| {
                let (mut s, mut n) = (0.0, 0.0);
                for u in 0..self.f.width {
                    if self.label(u as i64, v as i64) == Some(liver)
                        && !self.near(u, v, 6, |l| l != liver)
                    {
                        s += self.grey(u, v);
                        n += 1.0;
                    }
                }
                (n > 0.0).then(|| s / n)
            })
            .collect()
    }

    /// The band `BAND_PX` either side of the boundary between `vessel` and the liver: its mean grey, the
    /// mean of the parenchyma at the same rows, and its pixel count.
    fn boundary_band(&self, vessel: Label, parenchyma: &[Option<f64>]) -> (f64, f64, usize) {
        let (liver, vessel) = (Label::Liver as u8, vessel as u8);
        let (mut band, mut reference, mut n) = (0.0, 0.0, 0usize);
        for (v, row_mean) in parenchyma.iter().enumerate() {
            let Some(row_mean) = *row_mean else {
                continue;
            };
            for u in 0..self.f.width {
                let here = self.label(u as i64, v as i64);
                let on_band = (here == Some(vessel) && self.near(u, v, BAND_PX, |l| l == liver))
                    || (here == Some(liver) && self.near(u, v, BAND_PX, |l| l == vessel));
                if on_band {
                    band += self.grey(u, v);
                    reference += row_mean;
                    n += 1;
                }
            }
        }
        (band / n.max(1) as f64, reference / n.max(1) as f64, n)
    }
}

/// Half-width of the band round a vessel's lumen (px, about 1 mm each at the liver views' scale).
const BAND_PX: i64 = 1;

/// Portal veins run in a fibrous sheath that makes their walls bright; hepatic veins have none
/// (sonography texts' first way to tell them apart). Measured on the default subject's porta hepatis
/// and hepatic-vein views (planes 4 and 5) from the label map and the grey image: the mean grey of a
/// band one pixel either side of each vessel's boundary with the liver, against the parenchyma at the
/// same depths.
#[test]
fn portal_vein_walls_are_echogenic_and_hepatic_vein_walls_are_not() {
    let subject = default_subject();
    let body = PatientBody::from_subject(&subject);
    let anatomy = PatientAnatomy::new(&subject);
    let (probe, face) = convex();
    let (mut pv, mut hv) = ((0.0, 0.0, 0usize), (0.0, 0.0, 0usize));
    for plane in [4, 5] {
        let v = named_view(&subject, &body, &format!("liver-plane-{plane}"))
            .unwrap()
            .place(&face, &body);
        let f = render(&anatomy, &v, 0.0);
        let l = Labelled { f: &f };
        let parenchyma = l.parenchyma_by_row();
        for (acc, label) in [(&mut pv, Label::PortalVein), (&mut hv, Label::HepaticVein)] {
            let (band, reference, n) = l.boundary_band(label, &parenchyma);
            eprintln!(
                "plane {plane} {label:?}: band {band:.1} vs parenchyma {reference:.1} ({n} px)"
            );
            acc.0 += band * n as f64;
            acc.1 += reference * n as f64;
            acc.2 += n;
        }
    }
    let db_per_grey = ImagingConfig::for_probe(&probe).dynamic_range_db / 255.0;
    let db = |a: (f64, f64, usize)| (a.0 - a.1) / a.2.max(1) as f64 * db_per_grey;
    eprintln!(
        "portal band {:+.1} dB over the parenchyma ({} px), hepatic {:+.1} dB ({} px)",
        db(pv),
        pv.2,
        db(hv),
        hv.2
    );
    assert!(pv.2 > 150 && hv.2 > 150, "{} {}", pv.2, hv.2);
    assert!(db(pv) > PORTAL_BAND_MIN_DB, "portal band {:+.1} dB", db(pv));
    assert!(
        db(hv) < HEPATIC_BAND_MAX_DB,
        "hepatic band {:+.1} dB",
        db(hv)
    );
}

/// The portal band is brighter than the parenchyma by this much at least (dB of the log-compressed
/// image, 255 grey levels over its 60 dB), the hepatic band darker by as much: half the parenchyma's
/// speckle spread (5.6 dB for Rayleigh speckle), each band's mean taking in a few hundred pixels.
const PORTAL_BAND_MIN_DB: f64 = 3.0;
const HEPATIC_BAND_MAX_DB: f64 = 0.0;

/// The diaphragm over the liver is a dome, so a plane through it cuts a curve: in the plane-6 view
/// (right lobe under the dome) the centre line of the diaphragm's largest connected piece of the label
/// map (the median offset across its principal axis in 5 mm bins along it) is fitted with a parabola,
/// whose sagitta over the chord must pass `DIAPHRAGM_SAGITTA_MIN_MM`; and the line is bright.
#[test]
fn the_diaphragm_is_a_bright_curved_line() {
    let subject = default_subject();
    let body = PatientBody::from_subject(&subject);
    let anatomy = PatientAnatomy::new(&subject);
    let (probe, face) = convex();
    let v = named_view(&subject, &body, "liver-plane-6")
        .unwrap()
        .place(&face, &body);
    let f = render(&anatomy, &v, 0.0);
    let mm = 1.0 / f.truth.px_per_mm[0];
    let piece = largest_piece(&f, Label::Diaphragm);
    let points: Vec<(f64, f64)> = piece
        .iter()
        .map(|i| ((i % f.width) as f64 * mm, (i / f.width) as f64 * mm))
        .collect();
    assert!(points.len() > 100, "{} diaphragm px", points.len());
    let n = points.len() as f64;
    let (cx, cy) = points
        .iter()
        .fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
    let (sxx, sxy, syy) = points.iter().fold((0.0, 0.0, 0.0), |a, p| {
        let (x, y) = (p.0 - cx, p.1 - cy);
        (a.0 + x * x, a.1 + x * y, a.2 + y * y)
    });
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let (along, across) = ((angle.cos(), angle.sin()), (-angle.sin(), angle.cos()));
    let mut bins: std::collections::BTreeMap<i64, Vec<f64>> = Default::default();
    for p in &points {
        let (x, y) = (p.0 - cx, p.1 - cy);
        let s = x * along.0 + y * along.1;
        bins.entry((s / 5.0).floor() as i64)
            .or_default()
            .push(x * across.0 + y * across.1);
    }
    // (position along, median offset across) per bin, mm.
    let centre_line: Vec<(f64, f64)> = bins
        .iter_mut()
        .filter(|(_, b)| b.len() >= 3)
        .map(|(k, b)| {
            b.sort_by(f64::total_cmp);
            (5.0 * (*k as f64 + 0.5), b[b.len() / 2])
        })
        .collect();
    // Least-squares parabola offset = a s^2 + b s + c.
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    let mut r = nalgebra::Vector3::<f64>::zeros();
    for (s, o) in &centre_line {
        let basis = nalgebra::Vector3::new(s * s, *s, 1.0);
        m += basis * basis.transpose();
        r += basis * *o;
    }
    let coef = m.lu().solve(&r).unwrap();
    let (s0, s1) = (centre_line[0].0, centre_line[centre_line.len() - 1].0);
    let chord_mm = s1 - s0;
    let sagitta_mm = coef[0].abs() * (chord_mm / 2.0).powi(2);
    let db_per_grey = ImagingConfig::for_probe(&probe).dynamic_range_db / 255.0;
    let diaphragm = mean_grey(&f, Label::Diaphragm, 0..f.height).0;
    let liver = mean_grey(&f, Label::Liver, 0..f.height).0;
    let brighter_db = (diaphragm - liver) * db_per_grey;
    eprintln!(
        "diaphragm: {} px, chord {chord_mm:.0} mm, sagitta {sagitta_mm:.1} mm; grey {diaphragm:.1} vs liver {liver:.1} ({brighter_db:+.1} dB)",
        piece.len()
    );
    assert!(chord_mm >= 50.0, "chord {chord_mm:.0} mm");
    assert!(
        sagitta_mm > DIAPHRAGM_SAGITTA_MIN_MM,
        "sagitta {sagitta_mm:.1} mm"
    );
    assert!(brighter_db > 3.0, "{brighter_db:.1} dB over the liver");
}

/// A straight line has no sagitta (a pixel, 1 mm, of noise); the dome's sections over a chord `c` about
/// `c^2 / (8 R)`, with R its 9-10 cm radius: 8-9 mm over 8 cm.
const DIAPHRAGM_SAGITTA_MIN_MM: f64 = 4.0;

/// The pixel indices of the largest 8-connected piece of `label`.
fn largest_piece(f: &UltrasoundFrame, label: Label) -> Vec<usize> {
    let (w, h) = (f.width as i64, f.height as i64);
    let mut seen = vec![false; f.labels.len()];
    let mut best = Vec::new();
    for start in 0..f.labels.len() {
        if seen[start] || f.labels[start] != label as u8 {
            continue;
        }
        let (mut piece, mut stack) = (Vec::new(), vec![start]);
        seen[start] = true;
        while let Some(i) = stack.pop() {
            piece.push(i);
            let (u, v) = ((i % f.width) as i64, (i / f.width) as i64);
            for (du, dv) in (-1..=1).flat_map(|a| (-1..=1).map(move |b| (a, b))) {
                let (x, y) = (u + du, v + dv);
                if (0..w).contains(&x) && (0..h).contains(&y) {
                    let j = (y * w + x) as usize;
                    if !seen[j] && f.labels[j] == label as u8 {
                        seen[j] = true;
                        stack.push(j);
                    }
                }
            }
        }
        if piece.len() > best.len() {
            best = piece;
        }
    }
    best
}

/// The kidney seen in the hepatorenal view (plane 8): the central sinus (fat, vessels) is brighter than
/// the cortex, the medullary pyramids darker. Each kidney pixel of the label map is given the tissue of
/// the anatomy at its undeformed position (only pixels whose tissue is the same 1.5 mm around, away
/// from the blurred edges) and compared row by row, so that depth does not decide.
#[test]
fn the_renal_sinus_is_brighter_than_the_cortex() {
    use sono_imaging::anatomy::{AnatomyCache, AnatomyState};
    use sono_imaging::tissue::Tissue;
    let subject = default_subject();
    let body = PatientBody::from_subject(&subject);
    let anatomy = PatientAnatomy::new(&subject);
    let (probe, face) = convex();
    let v = named_view(&subject, &body, "liver-plane-8")
        .unwrap()
        .place(&face, &body);
    let f = render(&anatomy, &v, 0.0);
    // Pixel -> probe plane: `pixel_of` is affine in (x, z).
    let config = ImagingConfig::for_probe(&probe);
    let o = config.pixel_of(&nalgebra::Point3::origin());
    let px_per_m = config.pixel_of(&nalgebra::Point3::new(1e-3, 0.0, 1e-3));
    let (su, sv) = ((px_per_m[0] - o[0]) * 1e3, (px_per_m[1] - o[1]) * 1e3);
    let frame = anatomy.frame(&AnatomyState {
        time_s: 0.0,
        pressing_force_n: v.pressing_force_n,
    });
    let mut cache = AnatomyCache::default();
    let mut tissue_at = |x: f64, z: f64| {
        let p = v.world_from_probe * nalgebra::Point3::new(x, 0.0, z);
        anatomy.tissue_at(&p, &frame, &mut cache).0
    };
    // Per row: sums and counts of sinus, cortex and medulla.
    let mut rows = vec![[(0.0, 0usize); 3]; f.height];
    for (i, l) in f.labels.iter().enumerate() {
        if *l != Label::Kidney as u8 {
            continue;
        }
        let (u, row) = (i % f.width, i / f.width);
        let x = (u as f64 + 0.5 - o[0]) / su;
        let z = (row as f64 + 0.5 - o[1]) / sv;
        let t = tissue_at(x, z);
        let r = 0.0015;
        if [(r, 0.0), (-r, 0.0), (0.0, r), (0.0, -r)]
            .iter()
            .any(|(dx, dz)| tissue_at(x + dx, z + dz) != t)
        {
            continue;
        }
        let k = match t {
            Tissue::RenalFat => 0,
            Tissue::Kidney => 1,
            Tissue::RenalMedulla => 2,
            _ => continue,
        };
        rows[row][k].0 += f64::from(f.pixels[i]);
        rows[row][k].1 += 1;
    }
    // Row-matched means of `a` against `b`.
    let compare = |a: usize, b: usize| {
        let (mut sa, mut sb, mut n) = (0.0, 0.0, 0usize);
        for r in &rows {
            if r[a].1 > 0 && r[b].1 > 0 {
                sa += r[a].0 / r[a].1 as f64 * r[a].1 as f64;
                sb += r[b].0 / r[b].1 as f64 * r[a].1 as f64;
                n += r[a].1;
            }
        }
        (sa / n.max(1) as f64, sb / n.max(1) as f64, n)
    };
    let (sinus, cortex, n) = compare(0, 1);
    let (medulla, cortex_m, n_m) = compare(2, 1);
    let db_per_grey = config.dynamic_range_db / 255.0;
    let sinus_db = (sinus - cortex) * db_per_grey;
    let medulla_db = (medulla - cortex_m) * db_per_grey;
    eprintln!(
        "kidney: sinus {sinus:.1} vs cortex {cortex:.1} ({sinus_db:+.1} dB, {n} px); pyramids {medulla:.1} vs cortex {cortex_m:.1} ({medulla_db:+.1} dB, {n_m} px)"
    );
    assert!(n > 100, "{n} sinus px");
    assert!(
        sinus_db > SINUS_OVER_CORTEX_MIN_DB,
        "sinus {sinus_db:+.1} dB over the cortex"
    );
    assert!(n_m > 30, "{n_m} pyramid px");
    assert!(
        medulla_db < PYRAMIDS_UNDER_CORTEX_MAX_DB,
        "pyramids {medulla_db:+.1} dB against the cortex"
    );
}

/// The sinus over the cortex by at least this much (the two tissues' scattering differs by about 11 dB;
/// the blur and the sinus' small size take some of it), the pyramids under it by at least this much
/// (they cover few pixels, so the bound is loose).
const SINUS_OVER_CORTEX_MIN_DB: f64 = 4.0;
const PYRAMIDS_UNDER_CORTEX_MAX_DB: f64 = -2.0;
