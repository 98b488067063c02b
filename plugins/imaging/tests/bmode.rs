//! The synthetic B-mode image shows what the anatomy says, checked by image analysis rather than by the
//! geometry code that built it: dark lumens where the truth puts the arteries, speckle that moves with
//! the tissue, shadows where the probe lifts off, a jugular vein that flattens under force, and
//! determinism per seed.

use nalgebra::{Isometry3, Translation3, Vector3};
use sono_imaging::anatomy::PatientAnatomy;
use sono_imaging::bmode::{BmodeRenderer, ImagingConfig, ProbeView, UltrasoundFrame};
use sono_imaging::speckle::ScatterField;
use sono_imaging::tissue::Label;
use sono_imaging::views::{StaticView, named_view, press_onto_skin};
use sono_sim::contact::{ContactConfig, ContactField, ProbeTwist, compute_contact};
use sono_sim::patient::body::PatientBody;
use sono_sim::probe::{FaceElement, ProbeSpec};
use sono_sim::subject::{Split, Subject};

fn face() -> Vec<FaceElement> {
    ProbeSpec::load(&sono_sim::assets::probe("linear_l11_5"))
        .unwrap()
        .face_elements()
}

fn default_subject() -> Subject {
    Subject::load(&sono_sim::assets::subject("default")).unwrap()
}

fn place(subject: &Subject, view: &str) -> StaticView {
    let body = PatientBody::from_subject(subject);
    named_view(subject, &body, view)
        .unwrap()
        .place(&face(), &body)
}

/// One linear frame of `subject` from a placed view.
fn render_view(subject: &Subject, v: &StaticView, seed: u64) -> UltrasoundFrame {
    render(
        subject,
        &v.world_from_probe,
        &v.contact,
        v.pressing_force_n,
        seed,
    )
}

fn render(
    subject: &Subject,
    pose: &Isometry3<f64>,
    contact: &ContactField,
    force_n: f64,
    seed: u64,
) -> UltrasoundFrame {
    BmodeRenderer::new(ImagingConfig::linear()).render(
        &PatientAnatomy::new(subject),
        &ScatterField { seed },
        &ProbeView {
            world_from_probe: pose,
            face: &face(),
            contact,
            time_s: 0.0,
            pressing_force_n: force_n,
        },
    )
}

/// Dark connected regions of the image after a 7 x 7 box mean (speckle suppressed), below half the
/// median brightness (the half-level contour sits on a lumen's edge): (centroid, area).
fn dark_blobs(f: &UltrasoundFrame) -> Vec<([f64; 2], usize)> {
    let (w, h) = (f.width, f.height);
    let r = 3i64;
    let mut smooth = vec![0.0; w * h];
    for v in 0..h as i64 {
        for u in 0..w as i64 {
            let (mut s, mut n) = (0.0, 0.0);
            for dv in -r..=r {
                for du in -r..=r {
                    let (uu, vv) = (u + du, v + dv);
                    if uu >= 0 && vv >= 0 && uu < w as i64 && vv < h as i64 {
                        s += f64::from(f.pixels[vv as usize * w + uu as usize]);
                        n += 1.0;
                    }
                }
            }
            smooth[v as usize * w + u as usize] = s / n;
        }
    }
    let mut sorted: Vec<f64> = smooth[20 * w..].to_vec();
    sorted.sort_by(f64::total_cmp);
    let threshold = 0.5 * sorted[sorted.len() / 2];
    let dark: Vec<bool> = smooth.iter().map(|s| *s < threshold).collect();
    connected_regions(&dark, w, h)
}

/// The 4-connected regions of `mask` (`w` x `h`, row-major): (centroid in px, area in px).
fn connected_regions(mask: &[bool], w: usize, h: usize) -> Vec<([f64; 2], usize)> {
    let mut seen = vec![false; w * h];
    let mut regions = Vec::new();
    for start in 0..w * h {
        if seen[start] || !mask[start] {
            continue;
        }
        let (mut stack, mut su, mut sv, mut n) = (vec![start], 0.0, 0.0, 0usize);
        seen[start] = true;
        while let Some(i) = stack.pop() {
            let (u, v) = (i % w, i / w);
            su += u as f64;
            sv += v as f64;
            n += 1;
            let neighbours = [
                (u > 0).then(|| i - 1),
                (u + 1 < w).then(|| i + 1),
                (v > 0).then(|| i - w),
                (v + 1 < h).then(|| i + w),
            ];
            for j in neighbours.into_iter().flatten() {
                if !seen[j] && mask[j] {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
        regions.push(([su / n as f64, sv / n as f64], n));
    }
    regions
}

/// The dark blob nearest to `centre_px` and its distance in mm.
fn nearest_blob(
    blobs: &[([f64; 2], usize)],
    centre_px: [f64; 2],
    px_per_mm: [f64; 2],
) -> (usize, f64, usize) {
    blobs
        .iter()
        .enumerate()
        .filter(|(_, (_, n))| *n > 40)
        .map(|(i, (c, n))| {
            let d = (((c[0] - centre_px[0]) / px_per_mm[0]).powi(2)
                + ((c[1] - centre_px[1]) / px_per_mm[1]).powi(2))
            .sqrt();
            (i, d, *n)
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .expect("some dark blob")
}

#[test]
fn the_true_artery_centre_is_where_the_image_shows_the_dark_lumen() {
    let mut subjects = vec![default_subject()];
    subjects.extend((1..4).map(|s| Subject::generate(Split::Train, s)));
    for subject in &subjects {
        let v = place(subject, "carotid-low");
        let f = render_view(subject, &v, 1);
        let artery = f
            .truth
            .artery()
            .expect("the low carotid view shows the artery");
        let blobs = dark_blobs(&f);
        let (_, d_mm, area) = nearest_blob(&blobs, artery.centre_px, f.truth.px_per_mm);
        let r_px = ((area as f64) / std::f64::consts::PI).sqrt();
        let r_truth = 0.5 * (artery.radius_px[0] + artery.radius_px[1]);
        eprintln!(
            "{}: dark lumen {d_mm:.2} mm from the true centre, radius {r_px:.1} px vs {r_truth:.1} px",
            subject.id
        );
        assert!(
            d_mm < 1.5,
            "{}: nearest dark lumen {d_mm:.2} mm from the artery centre",
            subject.id
        );
        // The bright wall's echo, blurred by the PSF (0.5 mm lateral, so about 1 mm at 2 sigma) and the
        // 7 px box (+-0.46 mm), reaches into the lumen: its dark core is smaller than the lumen by up to
        // about 1.2 mm, never larger.
        let px_per_mm = 0.5 * (f.truth.px_per_mm[0] + f.truth.px_per_mm[1]);
        let short_mm = (r_truth - r_px) / px_per_mm;
        assert!(
            (-0.3..1.2).contains(&short_mm),
            "{}: dark lumen radius {r_px:.1} px against {r_truth:.1} px ({short_mm:.2} mm short)",
            subject.id
        );
    }
}

/// Lumens by plain analysis of the grey image (not the label map): pixels darker than half the median
/// grey of the image below the skin (the lumen is anechoic; speckle falls that low in a few per cent of
/// pixels, in specks of a few pixels), a morphological opening of that dark mask by a disc of
/// `OPENING_RADIUS_PX` (erosion, then dilation: it removes the dark specks of speckle and cuts dark
/// bridges narrower than the disc), then 4-connected regions of a lumen's size, 2 to 10 mm across (as
/// circles of the same area). Returns each region's centroid (px) and area (px).
fn lumens_by_threshold(f: &UltrasoundFrame) -> Vec<([f64; 2], usize)> {
    const OPENING_RADIUS_PX: i64 = 2;
    let (w, h) = (f.width, f.height);
    let mut sorted: Vec<u8> = f.pixels[20 * w..].to_vec();
    sorted.sort_unstable();
    let threshold = sorted[sorted.len() / 2] / 2;
    let dark: Vec<bool> = f.pixels.iter().map(|p| *p < threshold).collect();
    let disc: Vec<(i64, i64)> = (-OPENING_RADIUS_PX..=OPENING_RADIUS_PX)
        .flat_map(|dv| (-OPENING_RADIUS_PX..=OPENING_RADIUS_PX).map(move |du| (du, dv)))
        .filter(|(du, dv)| du * du + dv * dv <= OPENING_RADIUS_PX * OPENING_RADIUS_PX)
        .collect();
    // Outside the image counts as not dark for the erosion.
    let at = |m: &[bool], u: i64, v: i64| {
        u >= 0 && v >= 0 && u < w as i64 && v < h as i64 && m[v as usize * w + u as usize]
    };
    let morph = |m: &[bool], all: bool| -> Vec<bool> {
        (0..w * h)
            .map(|i| {
                let (u, v) = ((i % w) as i64, (i / w) as i64);
                let mut hits = disc.iter().map(|(du, dv)| at(m, u + du, v + dv));
                if all {
                    hits.all(|b| b)
                } else {
                    hits.any(|b| b)
                }
            })
            .collect()
    };
    let opened = morph(&morph(&dark, true), false);
    let px_mm2 = f.truth.px_per_mm[0] * f.truth.px_per_mm[1];
    let area_px = |d_mm: f64| std::f64::consts::PI * (0.5 * d_mm).powi(2) * px_mm2;
    let (min_area, max_area) = (area_px(2.0), area_px(10.0));
    connected_regions(&opened, w, h)
        .into_iter()
        .filter(|(_, n)| (min_area..=max_area).contains(&(*n as f64)))
        .collect()
}

#[test]
fn bifurcation_views_show_two_lumens() {
    // Just above the flow divider the internal and external carotid are two lumens with their walls
    // and tissue between them: a threshold, an opening and connected regions of the grey image find
    // one lumen-sized dark region at each, each centred on its vessel and about its size.
    bifurcation_shows_two_lumens(&default_subject());
}

fn bifurcation_shows_two_lumens(subject: &Subject) {
    let v = place(subject, "carotid-bifurcation");
    let f = render_view(subject, &v, 1);
    assert!(f.truth.bifurcation_visible, "{}", subject.id);
    let regions = lumens_by_threshold(&f);
    eprintln!(
        "{}: lumen-sized dark regions (centroid px, area px): {regions:?}",
        subject.id
    );
    let [mu, mv] = f.truth.px_per_mm;
    let mut matched = Vec::new();
    for lumen in &f.truth.lumens {
        let (i, d_mm) = regions
            .iter()
            .enumerate()
            .map(|(i, (c, _))| {
                let d = ((c[0] - lumen.centre_px[0]) / mu).hypot((c[1] - lumen.centre_px[1]) / mv);
                (i, d)
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap_or_else(|| panic!("{}: no lumen-sized dark region", subject.id));
        let found_mm = 2.0 * (regions[i].1 as f64 / (std::f64::consts::PI * mu * mv)).sqrt();
        let true_mm = 2.0 * lumen.radius_px[1] / mv;
        eprintln!(
            "{}: {:?}: region {i} at {d_mm:.2} mm, {found_mm:.1} mm across (lumen {true_mm:.1} mm)",
            subject.id, lumen.label
        );
        assert!(
            d_mm < 1.5,
            "{}: {:?}: nearest lumen-sized dark region {d_mm:.2} mm away",
            subject.id,
            lumen.label
        );
        // The bright wall's echo, blurred by the PSF (up to about 1 mm into the lumen where the beam is
        // 0.5 mm wide), and the opening eat into the lumen's edge; two lumens merged into one region
        // would be far larger than either.
        assert!(
            (0.45 * true_mm..1.15 * true_mm).contains(&found_mm),
            "{}: {:?}: dark region {found_mm:.1} mm across for a {true_mm:.1} mm lumen",
            subject.id,
            lumen.label
        );
        matched.push(i);
    }
    assert_eq!(matched.len(), 2, "{}", subject.id);
    assert_ne!(
        matched[0], matched[1],
        "{}: internal and external carotid should be two separate lumens",
        subject.id
    );
}

#[test]
fn the_carotid_wall_is_echogenic_with_posterior_enhancement_below_the_lumen() {
    // The wall (intima-media and adventitia) is a bright ring: its mean grey, over the wall band of the
    // label map, is well over the lumen's and over the image's median; and the tissue below the lumen
    // is brighter than the same depth beside it, as blood attenuates less than tissue.
    let subject = default_subject();
    let v = place(&subject, "carotid-low");
    let f = render_view(&subject, &v, 1);
    let artery = *f.truth.artery().expect("the artery is in view");
    let (w, h) = (f.width, f.height);
    let mv = f.truth.px_per_mm[1];
    let grey = |u: usize, v: usize| f64::from(f.pixels[v * w + u]);
    let label = |u: usize, v: usize| Label::from_code(f.labels[v * w + u]);
    // Distance from the artery's centre, in lumen radii.
    let rel = |u: usize, v: usize| {
        ((u as f64 + 0.5 - artery.centre_px[0]) / artery.radius_px[0])
            .hypot((v as f64 + 0.5 - artery.centre_px[1]) / artery.radius_px[1])
    };
    let mean = |xs: &[f64]| xs.iter().sum::<f64>() / xs.len().max(1) as f64;
    let (mut near, mut far, mut lumen) = (Vec::new(), Vec::new(), Vec::new());
    for v in 0..h {
        for u in 0..w {
            let r = rel(u, v);
            match label(u, v) {
                // The carotid's wall, not the jugular's.
                Label::VesselWall if r < 1.6 => {
                    if (v as f64) < artery.centre_px[1] {
                        near.push(grey(u, v));
                    } else {
                        far.push(grey(u, v));
                    }
                }
                Label::CommonCarotid if r < 0.7 => lumen.push(grey(u, v)),
                _ => {}
            }
        }
    }
    let mut sorted: Vec<u8> = f.pixels[20 * w..].to_vec();
    sorted.sort_unstable();
    let median = f64::from(sorted[sorted.len() / 2]);
    let (near_mean, far_mean, lumen_mean) = (mean(&near), mean(&far), mean(&lumen));
    // Posterior enhancement: rows 1 to 4 mm below the far wall, under the middle half of the lumen,
    // against the same rows in columns whose tissue above is skin, fat and muscle only.
    let wall_bottom = (0..h)
        .rev()
        .find(|v| label(artery.centre_px[0] as usize, *v) == Label::VesselWall)
        .unwrap();
    let rows = (wall_bottom + mv as usize)..(wall_bottom + (4.0 * mv) as usize).min(h);
    let plain = |u: usize| {
        (0..rows.end).all(|v| {
            matches!(
                label(u, v),
                Label::Skin | Label::Fat | Label::Muscle | Label::Background
            )
        })
    };
    let (mut below, mut beside) = (Vec::new(), Vec::new());
    for u in 0..w {
        let under = (u as f64 + 0.5 - artery.centre_px[0]).abs() < 0.5 * artery.radius_px[0];
        if !under && !plain(u) {
            continue;
        }
        for v in rows.clone() {
            if label(u, v) == Label::Muscle {
                if under {
                    below.push(grey(u, v))
                } else {
                    beside.push(grey(u, v))
                }
            }
        }
    }
    let (below_mean, beside_mean) = (mean(&below), mean(&beside));
    eprintln!(
        "carotid wall: near {near_mean:.1} ({} px), far {far_mean:.1} ({} px); lumen {lumen_mean:.1}; \
         image median {median:.0}; below the lumen {below_mean:.1} ({} px) vs beside {beside_mean:.1} \
         ({} px)",
        near.len(),
        far.len(),
        below.len(),
        beside.len()
    );
    // Grey levels in dB: 255 levels over the 55 dB dynamic range. A wall reads as echogenic when it
    // is clearly brighter than the tissue around it: 6 dB (twice the echo amplitude, 28 grey levels)
    // over the image's median, and far over the anechoic lumen.
    let db = |a: f64, b: f64| (a - b) / (255.0 / 55.0);
    for (which, wall) in [("near", near_mean), ("far", far_mean)] {
        assert!(
            db(wall, median) > 6.0,
            "{which} wall {wall:.1} is not 6 dB over the median {median:.0}"
        );
        assert!(
            db(wall, lumen_mean) > 20.0,
            "{which} wall {wall:.1} is not 20 dB over the lumen {lumen_mean:.1}"
        );
    }
    // Blood attenuates 0.15 dB/cm/MHz against muscle's 0.96: through a 6.5 mm lumen at 7.5 MHz the
    // round trip saves about 8 dB, less what the wall takes; 3 dB (twice the power) is a visible
    // brightening.
    assert!(below.len() > 50 && beside.len() > 100);
    assert!(
        db(below_mean, beside_mean) > 3.0,
        "no posterior enhancement: {below_mean:.1} below the lumen, {beside_mean:.1} beside"
    );
}

fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma).powi(2);
        sbb += (y - mb).powi(2);
    }
    sab / (saa * sbb).sqrt()
}

#[test]
fn speckle_moves_with_the_tissue() {
    let subject = default_subject();
    let v = place(&subject, "carotid-low");
    let shift_m = 0.001;
    let moved = v.world_from_probe
        * Isometry3::from_parts(Translation3::new(shift_m, 0.0, 0.0), Default::default());
    // The contact (coupling and compression) recomputed at the shifted pose, as the sim would.
    let mut moved_contact = ContactField::default();
    compute_contact(
        &ContactConfig::default(),
        &face(),
        &moved,
        &ProbeTwist::default(),
        &PatientBody::from_subject(&subject),
        0.0,
        &mut moved_contact,
    );
    let a = render_view(&subject, &v, 3);
    let b = render(&subject, &moved, &moved_contact, v.pressing_force_n, 3);
    let fresh = render_view(&subject, &v, 4);
    let du = (shift_m * 1e3 * a.truth.px_per_mm[0]).round() as usize;
    // A patch of muscle below the artery, re-aligned by the shift; the skin under the moved probe
    // curves, so its press (and the tissue's compression) differs a little: the best of a few pixels of
    // vertical re-alignment counts (the speckle is as fine as the PSF: 0.3 mm along the beam).
    // Each row's mean removed, so the depth-dependent brightness shared by any two images does not count.
    let patch = |f: &UltrasoundFrame, u0: usize, dv: i64| -> Vec<f64> {
        let mut out = Vec::new();
        for v in 150..230i64 {
            let v = (v + dv) as usize;
            let r: Vec<f64> = (u0..u0 + 80)
                .map(|u| f64::from(f.pixels[v * f.width + u]))
                .collect();
            let m = r.iter().sum::<f64>() / r.len() as f64;
            out.extend(r.into_iter().map(|x| x - m));
        }
        out
    };
    let pa = patch(&a, 90, 0);
    let (dv, same) = (-3..=3)
        .map(|dv| (dv, correlation(&pa, &patch(&b, 90 - du, dv))))
        .max_by(|x, y| x.1.total_cmp(&y.1))
        .unwrap();
    let other = (-3..=3)
        .map(|dv| correlation(&pa, &patch(&fresh, 90, dv)))
        .max_by(f64::total_cmp)
        .unwrap();
    eprintln!("speckle: best vertical re-alignment {dv} px");
    eprintln!("speckle: re-aligned after 1 mm r = {same:.3}; new scatterer field r = {other:.3}");
    assert!(same > 0.8, "re-aligned speckle correlates only {same:.3}");
    assert!(
        other.abs() < 0.2,
        "a new scatterer field correlates {other:.3}"
    );
}

#[test]
fn lifting_half_the_probe_off_the_skin_darkens_that_half() {
    let subject = default_subject();
    let v = place(&subject, "carotid-low");
    let face = face();
    let mut half = v.contact.clone();
    let lanes = face.iter().map(|e| e.lateral_index).max().unwrap() + 1;
    for (e, c) in face.iter().zip(half.elements.iter_mut()) {
        if e.lateral_index > lanes / 2 {
            // 5 mm off the skin: beyond what a gel layer couples.
            c.in_contact = false;
            c.penetration_m = 0.0;
            c.gap_m = 0.005;
        }
    }
    let f = render(&subject, &v.world_from_probe, &half, v.pressing_force_n, 1);
    let mean = |u0: usize, u1: usize| {
        let mut s = 0.0;
        for v in 20..f.height {
            for u in u0..u1 {
                s += f64::from(f.pixels[v * f.width + u]);
            }
        }
        s / ((f.height - 20) * (u1 - u0)) as f64
    };
    let (coupled, lifted) = (mean(0, 100), mean(160, 256));
    eprintln!("half lifted: coupled half {coupled:.1}, lifted half {lifted:.1}");
    assert!(
        lifted < 0.2 * coupled,
        "lifted half {lifted:.1} vs coupled {coupled:.1}"
    );
    assert!(f.truth.coupled_fraction < 0.6);
}

#[test]
fn the_jugular_vein_flattens_with_force() {
    let subject = default_subject();
    let body = PatientBody::from_subject(&subject);
    let spec = named_view(&subject, &body, "carotid-low").unwrap();
    let mut areas = Vec::new();
    for force in [1.0, 3.0, 6.0] {
        let v = press_onto_skin(&face(), &body, &spec.skin, spec.rotation, force);
        let f = render_view(&subject, &v, 1);
        let area = f
            .labels
            .iter()
            .filter(|l| **l == Label::JugularVein as u8)
            .count();
        let artery = f
            .labels
            .iter()
            .filter(|l| **l == Label::CommonCarotid as u8)
            .count();
        areas.push((force, area, artery));
    }
    eprintln!("jugular and carotid pixels by force: {areas:?}");
    assert!(
        areas[0].1 > areas[1].1 && areas[1].1 > areas[2].1,
        "jugular area should fall with force: {areas:?}"
    );
    assert!(
        areas[2].1 * 3 < areas[0].1,
        "at 6 N the jugular is mostly collapsed: {areas:?}"
    );
    let (a0, a2) = (areas[0].2 as f64, areas[2].2 as f64);
    assert!(
        (a2 / a0 - 1.0).abs() < 0.25,
        "the artery stays round and open: {areas:?}"
    );
}

#[test]
fn images_are_deterministic_per_seed() {
    let subject = default_subject();
    let v = place(&subject, "carotid-low");
    let a = render_view(&subject, &v, 9);
    let b = render_view(&subject, &v, 9);
    let c = render_view(&subject, &v, 10);
    assert_eq!(a, b, "same seed, same image");
    assert_ne!(a.pixels, c.pixels, "another seed, another speckle");
    let _ = Vector3::<f64>::zeros();
}

#[test]
fn a_frame_is_the_same_on_any_number_of_threads() {
    let subject = default_subject();
    let v = place(&subject, "carotid-low");
    let on = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| render_view(&subject, &v, 3))
    };
    let one = on(1);
    assert!(one.pixels.iter().any(|p| *p > 0), "a coupled view");
    for threads in [2, 3, 8] {
        assert_eq!(on(threads), one, "{threads} threads");
    }
}

#[test]
fn frames_rendered_side_by_side_on_a_pool_are_the_frames_rendered_alone() {
    // Several threads hand renders to one pool, as parallel evaluation trials do: a worker waiting for
    // its scanlines picks up another render on its own thread.
    let subject = default_subject();
    let v = place(&subject, "carotid-low");
    let alone: Vec<UltrasoundFrame> = (0..3).map(|s| render_view(&subject, &v, s)).collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    std::thread::scope(|scope| {
        let runs: Vec<_> = (0..4)
            .map(|_| {
                scope.spawn(|| {
                    (0..3)
                        .map(|s| pool.install(|| render_view(&subject, &v, s)))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for run in runs {
            assert!(run.join().unwrap() == alone, "the same frames");
        }
    });
}

/// The imaging plugin on the default subject with the arm at home, stepped `updates` times by 10 ms.
fn imaging_app(delivery: sono_imaging::plugin::FrameDelivery, updates: usize) -> bevy::app::App {
    use bevy::app::App;
    use bevy::time::TimeUpdateStrategy;
    use sono_imaging::plugin::{ImagingPlugin, UltrasoundImager};
    use sono_sim::plugin::{Sim, SimPlugin};

    let world = sono_sim::world::shipped_world("linear_l11_5", "default", 0).unwrap();
    let anatomy = PatientAnatomy::new(&world.subject);
    let mut app = App::new();
    app.add_plugins(bevy::MinimalPlugins)
        .add_plugins((SimPlugin::default(), ImagingPlugin::default()))
        .insert_resource(TimeUpdateStrategy::ManualDuration(
            std::time::Duration::from_millis(10),
        ))
        .insert_resource(UltrasoundImager::new(
            BmodeRenderer::new(ImagingConfig::linear()),
            anatomy,
            ScatterField { seed: 0 },
        ))
        .insert_resource(delivery)
        .insert_resource(Sim(world));
    app.finish();
    app.cleanup();
    for _ in 0..updates {
        app.update();
    }
    app
}

#[test]
fn the_plugin_renders_at_thirty_hertz_after_the_step() {
    use sono_imaging::plugin::{FrameDelivery, LatestUltrasound};
    use sono_sim::plugin::Sim;

    let app = imaging_app(FrameDelivery::Immediate, 101);
    let latest = app.world().resource::<LatestUltrasound>();
    let t = app.world().resource::<Sim>().0.state().time_s;
    // One frame per 1/30 s of simulated time (the first at the first step).
    let expected = (t * 30.0).floor() as u64 + 1;
    assert!(
        (latest.frames_rendered as i64 - expected as i64).abs() <= 1,
        "{} frames in {t} s",
        latest.frames_rendered
    );
    let f = latest.frame.as_ref().unwrap();
    assert_eq!((f.width, f.height), (256, 256));
    // The arm is at home, in the air: no coupled scanline, a black image.
    assert!(f.truth.coupled_fraction < 1e-12);
    assert!(f.pixels.iter().all(|p| *p == 0));
}

/// Pipelined frames are published only when their reader settles them, all of them, in order, the
/// same frames as immediate delivery forms.
#[test]
fn pipelined_frames_wait_for_their_reader_and_are_the_immediate_ones() {
    use sono_imaging::plugin::{
        FrameDelivery, FramesInFlight, LatestUltrasound, LatestWristCamera, Settle, settle_frames,
    };

    let immediate = imaging_app(FrameDelivery::Immediate, 31);
    let mut pipelined = imaging_app(FrameDelivery::Pipelined, 31);
    let world = pipelined.world_mut();
    assert_eq!(world.resource::<LatestUltrasound>().frames_rendered, 0);
    let mut in_flight = world.remove_resource::<FramesInFlight>().unwrap();
    let mut latest = world.remove_resource::<LatestUltrasound>().unwrap();
    let mut wrist = world.remove_resource::<LatestWristCamera>().unwrap();
    assert!(!in_flight.is_empty());
    let mut seen = Vec::new();
    let published = settle_frames(
        &mut in_flight,
        &mut latest,
        &mut wrist,
        Settle::Before(u64::MAX),
        |latest, wrist| seen.push((latest.frames_rendered, latest.time_s, wrist.frame_index)),
    );
    assert!(in_flight.is_empty());
    let reference = immediate.world().resource::<LatestUltrasound>();
    assert!(
        reference.frames_rendered >= 9,
        "{}",
        reference.frames_rendered
    );
    assert_eq!(published as u64, reference.frames_rendered);
    for (k, (index, time_s, wrist_index)) in seen.iter().enumerate() {
        assert_eq!((*index, *wrist_index), (k as u64 + 1, k as u64 + 1));
        if k > 0 {
            assert!(*time_s > seen[k - 1].1);
        }
    }
    assert_eq!(latest.time_s.to_bits(), reference.time_s.to_bits());
    assert_eq!(latest.step, reference.step);
    // Debug text: a truth without an artery in view holds NaN, equal only as text.
    assert_eq!(
        format!("{:?}", latest.frame),
        format!("{:?}", reference.frame)
    );
    let reference_wrist = immediate.world().resource::<LatestWristCamera>();
    assert_eq!(
        format!("{:?}", wrist.frame),
        format!("{:?}", reference_wrist.frame)
    );
}
