//! B-mode image formation for a linear probe, per scanline (Burger et al. 2013 style): Beer-Lambert
//! attenuation by tissue, reflection at impedance interfaces (normal incidence), shadowing behind bone
//! and air (transmission lost at the interface), posterior enhancement behind fluid (little
//! attenuation), speckle from a tissue-indexed scatterer field, a separable Gaussian PSF, time-gain
//! compensation and log compression.
//!
//! Coupling: each scanline is weighted by the share of the probe elements at its lateral position that
//! touch the skin (from the contact model), so lifted parts of the probe go dark. Tissue compression: a
//! point seen at depth z under an element pressed d into the skin is tissue that was `d exp(-z / L)`
//! deeper along the beam, so structures move toward the probe with the press and speckle moves with them.

use nalgebra::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};
use sono_sim::contact::ContactField;
use sono_sim::probe::FaceElement;

use crate::neck::{NeckAnatomy, NeckFrame, NeckState, SectionCache, Vessel};
use crate::speckle::{EchoCache, ScatterField};
use crate::tissue::{Label, Tissue};

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct LinearImagingConfig {
    pub width_px: usize,
    pub height_px: usize,
    pub aperture_m: f64,
    pub depth_m: f64,
    pub frequency_hz: f64,
    pub scanlines: usize,
    pub samples_per_line: usize,
    pub dynamic_range_db: f64,
    /// PSF standard deviations (m).
    pub psf_axial_m: f64,
    pub psf_lateral_m: f64,
    /// Time-gain compensation: the attenuation it undoes (dB/cm/MHz, round trip).
    pub tgc_db_per_cm_mhz: f64,
    /// Depth over which the probe's press decays into the tissue (m).
    pub compression_decay_m: f64,
    /// Amplitude mapped to white (0 dB).
    pub reference_amplitude: f64,
    /// Weight of interface reflections against speckle.
    pub interface_gain: f64,
}

impl Default for LinearImagingConfig {
    fn default() -> Self {
        Self {
            width_px: 256,
            height_px: 256,
            aperture_m: 0.038,
            depth_m: 0.040,
            frequency_hz: 7.5e6,
            scanlines: 128,
            samples_per_line: 256,
            dynamic_range_db: 55.0,
            psf_axial_m: 0.0003,
            psf_lateral_m: 0.0005,
            tgc_db_per_cm_mhz: 0.6,
            compression_decay_m: 0.015,
            reference_amplitude: 1.0,
            interface_gain: 30.0,
        }
    }
}

/// Ground truth of one lumen in the image.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct LumenTruth {
    pub label: Label,
    /// Centre (u right, v down) in pixels, and radius in pixels along u and v.
    pub centre_px: [f64; 2],
    pub radius_px: [f64; 2],
}

/// Ground truth of a frame.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FrameTruth {
    /// Pixels per mm along u (lateral) and v (depth).
    pub px_per_mm: [f64; 2],
    /// The artery lumens the image plane cuts (common carotid, or internal and external above the
    /// bifurcation), inside the image.
    pub lumens: Vec<LumenTruth>,
    pub artery_present: bool,
    pub bifurcation_visible: bool,
    /// Share of scanlines coupled to the skin.
    pub coupled_fraction: f64,
}

impl FrameTruth {
    /// The main artery lumen (the common carotid, or the internal carotid above the bifurcation).
    pub fn artery(&self) -> Option<&LumenTruth> {
        self.lumens
            .iter()
            .find(|l| l.label == Label::CommonCarotid)
            .or_else(|| {
                self.lumens
                    .iter()
                    .find(|l| l.label == Label::InternalCarotid)
            })
    }
}

/// One ultrasound frame: grey image, label map, truth.
#[derive(Clone, Debug, PartialEq)]
pub struct UltrasoundFrame {
    pub width: usize,
    pub height: usize,
    /// Row-major, `v * width + u`.
    pub pixels: Vec<u8>,
    pub labels: Vec<u8>,
    pub truth: FrameTruth,
}

/// Where the probe is and what it touches.
#[derive(Clone, Copy, Debug)]
pub struct ProbeView<'a> {
    pub world_from_probe: &'a Isometry3<f64>,
    pub face: &'a [FaceElement],
    pub contact: &'a ContactField,
    pub time_s: f64,
    pub pressing_force_n: f64,
}

fn gaussian_kernel(sigma_samples: f64) -> Vec<f64> {
    let radius = (2.5 * sigma_samples).ceil().max(1.0) as i64;
    let mut k: Vec<f64> = (-radius..=radius)
        .map(|i| (-0.5 * (i as f64 / sigma_samples.max(1e-6)).powi(2)).exp())
        .collect();
    let sum: f64 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= sum);
    k
}

/// Per-scanline coupling (0..1) and press depth (m), from the face elements in contact.
fn coupling(view: &ProbeView, scanlines: usize, aperture_m: f64) -> (Vec<f64>, Vec<f64>) {
    let lanes = view
        .face
        .iter()
        .map(|e| e.lateral_index)
        .max()
        .map_or(1, |m| m + 1);
    let mut touch = vec![0.0; lanes];
    let mut press = vec![0.0; lanes];
    let mut count = vec![0.0; lanes];
    for (e, c) in view.face.iter().zip(&view.contact.elements) {
        count[e.lateral_index] += 1.0;
        if c.in_contact {
            touch[e.lateral_index] += 1.0;
            press[e.lateral_index] += c.penetration_m;
        }
    }
    let lane_at = |x: f64| {
        let f = ((x / aperture_m + 0.5) * lanes as f64).floor();
        (f.max(0.0) as usize).min(lanes - 1)
    };
    let mut couple = Vec::with_capacity(scanlines);
    let mut depth = Vec::with_capacity(scanlines);
    for i in 0..scanlines {
        let x = ((i as f64 + 0.5) / scanlines as f64 - 0.5) * aperture_m;
        let l = lane_at(x);
        let n: f64 = count[l];
        couple.push(if n > 0.0 { touch[l] / n } else { 0.0 });
        depth.push(if touch[l] > 0.0 {
            press[l] / touch[l]
        } else {
            0.0
        });
    }
    (couple, depth)
}

/// Convolves each scanline with `k` along depth.
fn blur_axial(field: &[f64], nl: usize, ns: usize, k: &[f64]) -> Vec<f64> {
    let h = (k.len() / 2) as i64;
    let mut out = vec![0.0; nl * ns];
    for i in 0..nl {
        let line = &field[i * ns..(i + 1) * ns];
        for kk in 0..ns {
            let mut acc = 0.0;
            for (j, w) in k.iter().enumerate() {
                let s = kk as i64 + j as i64 - h;
                if (0..ns as i64).contains(&s) {
                    acc += w * line[s as usize];
                }
            }
            out[i * ns + kk] = acc;
        }
    }
    out
}

/// Convolves across scanlines with `k`.
fn blur(field: &[f64], nl: usize, ns: usize, k: &[f64]) -> Vec<f64> {
    let h = (k.len() / 2) as i64;
    let mut out = vec![0.0; nl * ns];
    for i in 0..nl {
        for (j, w) in k.iter().enumerate() {
            let ii = i as i64 + j as i64 - h;
            if !(0..nl as i64).contains(&ii) {
                continue;
            }
            let src = &field[ii as usize * ns..(ii as usize + 1) * ns];
            let dst = &mut out[i * ns..(i + 1) * ns];
            for (d, s) in dst.iter_mut().zip(src) {
                *d += w * s;
            }
        }
    }
    out
}

/// Renders one linear-probe frame of the neck.
pub fn render_linear(
    config: &LinearImagingConfig,
    anatomy: &NeckAnatomy,
    scatter: &ScatterField,
    view: &ProbeView,
) -> UltrasoundFrame {
    let c = config;
    let frame = anatomy.frame(&NeckState {
        time_s: view.time_s,
        pressing_force_n: view.pressing_force_n,
    });
    let (nl, ns) = (c.scanlines, c.samples_per_line);
    let dz = c.depth_m / ns as f64;
    let (couple, press) = coupling(view, nl, c.aperture_m);
    let beam = view.world_from_probe.rotation * Vector3::z();
    let f_mhz = c.frequency_hz / 1e6;
    let np_per_db = 1.0 / 8.686;
    // Depth tables: TGC gain and exp(-z / L) of the compression model.
    let tgc: Vec<f64> = (0..ns)
        .map(|k| {
            (2.0 * c.tgc_db_per_cm_mhz * np_per_db * f_mhz * (k as f64 + 0.5) * dz * 100.0).exp()
        })
        .collect();
    let decay: Vec<f64> = (0..ns)
        .map(|k| (-(k as f64 + 0.5) * dz / c.compression_decay_m).exp())
        .collect();
    let mut rf_i = vec![0.0f64; nl * ns];
    let mut rf_q = vec![0.0f64; nl * ns];
    let mut labels_raw = vec![Label::Background as u8; nl * ns];
    for i in 0..nl {
        let x = ((i as f64 + 0.5) / nl as f64 - 0.5) * c.aperture_m;
        let mut transmit = 1.0;
        let mut prev = Tissue::Gel;
        let mut acoustics = prev.acoustics();
        let mut step_loss = 1.0;
        let mut interface = 0.0;
        let mut cache = EchoCache::default();
        let mut sections = SectionCache::default();
        let press_decay = (-press[i] / c.compression_decay_m).exp();
        for k in 0..ns {
            let z = (k as f64 + 0.5) * dz;
            let seen = view.world_from_probe * Point3::new(x, 0.0, z);
            // Tissue at original depth zeta below the skin is pushed u = press e^(-zeta / L) deeper, and is
            // seen at z = zeta + u - press; one fixed-point step from zeta = z + press inverts that (the
            // map contracts while press < L). Layers near the face thin, deep structures come closer.
            let zeta = z + press[i] * (1.0 - decay[k] * press_decay);
            let shift = press[i] * (-zeta / c.compression_decay_m).exp();
            let p_tissue = seen - beam * shift;
            let (tissue, label) = anatomy.tissue_at_cached(&p_tissue, &frame, &mut sections);
            labels_raw[i * ns + k] = label as u8;
            if tissue != prev {
                let a = tissue.acoustics();
                let (z1, z2) = (acoustics.impedance_mrayl, a.impedance_mrayl);
                let r = ((z1 - z2) / (z1 + z2)).powi(2);
                interface = transmit * r * c.interface_gain;
                transmit *= 1.0 - r;
                prev = tissue;
                acoustics = a;
                // Round-trip attenuation over one sample in this tissue.
                step_loss =
                    (-2.0 * a.attenuation_db_per_cm_mhz * np_per_db * f_mhz * dz * 100.0).exp();
            }
            let (mut echo_i, mut echo_q) = scatter.echo_cached(&p_tissue, &acoustics, &mut cache);
            echo_i = echo_i * transmit + interface;
            echo_q *= transmit;
            interface = 0.0;
            transmit *= step_loss;
            rf_i[i * ns + k] = echo_i * couple[i];
            rf_q[i * ns + k] = echo_q * couple[i];
        }
    }
    // PSF: separable Gaussian on the in-phase and quadrature fields, then the envelope, then TGC.
    let pitch = c.aperture_m / nl as f64;
    let kl = gaussian_kernel(c.psf_lateral_m / pitch);
    let ka = gaussian_kernel(c.psf_axial_m / dz);
    let bi = blur(&blur_axial(&rf_i, nl, ns, &ka), nl, ns, &kl);
    let bq = blur(&blur_axial(&rf_q, nl, ns, &ka), nl, ns, &kl);
    let env: Vec<f64> = bi
        .iter()
        .zip(&bq)
        .enumerate()
        .map(|(idx, (i, q))| (i * i + q * q).sqrt() * tgc[idx % ns])
        .collect();
    // Scan-convert to the output grid (nearest scanline, box over samples) and log-compress.
    let (w, h) = (c.width_px, c.height_px);
    let mut pixels = vec![0u8; w * h];
    let mut labels = vec![0u8; w * h];
    for v in 0..h {
        let k0 = v * ns / h;
        let k1 = ((v + 1) * ns / h).max(k0 + 1);
        for u in 0..w {
            let i = (u * nl / w).min(nl - 1);
            let mean = env[i * ns + k0..i * ns + k1].iter().sum::<f64>() / (k1 - k0) as f64;
            let db = 20.0 * (mean.max(1e-12) / c.reference_amplitude).log10();
            pixels[v * w + u] =
                (255.0 * ((db + c.dynamic_range_db) / c.dynamic_range_db).clamp(0.0, 1.0)) as u8;
            labels[v * w + u] = labels_raw[i * ns + (k0 + k1) / 2];
        }
    }
    let truth = truth(c, anatomy, &frame, view, &couple, &press);
    UltrasoundFrame {
        width: w,
        height: h,
        pixels,
        labels,
        truth,
    }
}

fn truth(
    c: &LinearImagingConfig,
    anatomy: &NeckAnatomy,
    frame: &NeckFrame,
    view: &ProbeView,
    couple: &[f64],
    press: &[f64],
) -> FrameTruth {
    let px_per_mm = [
        c.width_px as f64 / (c.aperture_m * 1e3),
        c.height_px as f64 / (c.depth_m * 1e3),
    ];
    let probe_from_world = view.world_from_probe.inverse();
    let elevation = view.world_from_probe.rotation * Vector3::y();
    let mut lumens = Vec::new();
    // Where each vessel's axis (running along world x) crosses the image plane: search x along the axis.
    let origin = view.world_from_probe.translation.vector;
    let offset = NeckAnatomy::frame_offset(frame);
    for vessel in [Vessel::Common, Vessel::Internal, Vessel::External] {
        let centre_at = |x: f64| {
            anatomy
                .sections(x, frame)
                .iter()
                .flatten()
                .find(|s| s.vessel == vessel)
                .map(|s| (s.centre_m + offset, s.radius_m))
        };
        let signed = |x: f64| centre_at(x).map(|(p, _)| (p.coords - origin).dot(&elevation));
        // Bracket the crossing within +-30 mm of the probe (and where the vessel exists), then bisect.
        let x_bif = anatomy.bifurcation_x_m() + offset.x;
        let (mut lo, mut hi) = match vessel {
            Vessel::Common => (origin.x - 0.03, (origin.x + 0.03).min(x_bif)),
            _ => ((origin.x - 0.03).max(x_bif + 1e-6), origin.x + 0.03),
        };
        // Pull the ends in to where the anatomy is defined (the neck surface ends at the jaw).
        while lo < hi && signed(lo).is_none() {
            lo += 0.001;
        }
        while hi > lo && signed(hi).is_none() {
            hi -= 0.001;
        }
        if lo >= hi {
            continue;
        }
        let (Some(slo), Some(shi)) = (signed(lo), signed(hi)) else {
            continue;
        };
        if slo * shi > 0.0 {
            continue;
        }
        let s_lo = slo;
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            let Some(sm) = signed(mid) else { break };
            if sm * s_lo > 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let Some((centre_tissue, radius)) = centre_at(0.5 * (lo + hi)) else {
            continue;
        };
        let in_probe = probe_from_world * centre_tissue;
        if in_probe.x.abs() > c.aperture_m / 2.0 || in_probe.z < 0.0 || in_probe.z > c.depth_m {
            continue;
        }
        // The press moves tissue toward the probe.
        let lane = (((in_probe.x / c.aperture_m + 0.5) * couple.len() as f64) as usize)
            .min(couple.len() - 1);
        // Undeformed depth below the face is zeta - press; the tissue there was pushed u(zeta) deeper.
        let zeta = in_probe.z + press[lane];
        let z_seen = in_probe.z + press[lane] * (-zeta / c.compression_decay_m).exp();
        // The beam meets the vessel obliquely when the axis is not along the elevation direction.
        let axis_tilt = elevation.x.abs().max(0.2);
        lumens.push(LumenTruth {
            label: vessel.label(),
            centre_px: [
                (in_probe.x / c.aperture_m + 0.5) * c.width_px as f64,
                z_seen / c.depth_m * c.height_px as f64,
            ],
            radius_px: [
                radius * 1e3 * px_per_mm[0] / axis_tilt,
                radius * 1e3 * px_per_mm[1],
            ],
        });
    }
    let artery_present = lumens
        .iter()
        .any(|l| l.label == Label::CommonCarotid || l.label == Label::InternalCarotid);
    let bifurcation_visible = lumens.iter().any(|l| l.label == Label::InternalCarotid)
        && lumens.iter().any(|l| l.label == Label::ExternalCarotid);
    FrameTruth {
        px_per_mm,
        lumens,
        artery_present,
        bifurcation_visible,
        coupled_fraction: couple.iter().filter(|c| **c > 0.5).count() as f64
            / couple.len().max(1) as f64,
    }
}
