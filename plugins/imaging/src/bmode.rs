//! B-mode image formation, per scanline (Burger et al. 2013 style): Beer-Lambert attenuation by tissue,
//! reflection at impedance interfaces (normal incidence), shadowing behind bone and air (transmission lost
//! at the interface), posterior enhancement behind fluid (little attenuation), speckle from a
//! tissue-indexed scatterer field, a separable Gaussian PSF, time-gain compensation, log compression and
//! scan conversion (bilinear, from scanlines and samples to the output grid) for linear and convex arrays.
//!
//! Coupling: each scanline is weighted by the share of the probe elements at its position along the
//! array that touch the skin (from the contact model), so lifted parts of the probe go dark. Tissue
//! compression: a point seen at depth z under an element pressed d into the skin is tissue that was
//! `d exp(-z / L)` deeper along the beam, so structures move toward the probe with the press and speckle
//! moves with them.
//!
//! The frame's ground truth (lumens, visible structures, plane class) is computed in [`crate::truth`].

use nalgebra::{Isometry3, Point3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sono_sim::contact::ContactField;
use sono_sim::probe::{FaceElement, ProbeFace, ProbeSpec};

use crate::anatomy::{AnatomyCache, AnatomyState, PatientAnatomy};
use crate::psf::{Beam, DepthKernels, MIN_LATERAL_SIGMA_LINES, gaussian_kernel};
use crate::speckle::{EchoCache, ScatterField, Scattering, lattice_spacing_m};
use crate::specular::{Interface, add_interface_echoes};
use crate::tissue::{Label, Tissue};
use crate::truth::frame_truth;
// The ground truth of a frame lives in `crate::truth`; re-exported here so that paths such as
// `sono_imaging::bmode::FrameTruth` keep working until their users move to `sono_imaging::truth`.
pub use crate::truth::{ArteryOffset, FrameTruth, LumenTruth};

/// The transducer's scan geometry in the probe's x-z plane.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ArrayGeometry {
    /// Parallel scanlines along z from a flat face of width `aperture_m`.
    Linear { aperture_m: f64 },
    /// Scanlines fanning from the centre of a convex face of radius `radius_m` over `sector_deg`.
    Convex { radius_m: f64, sector_deg: f64 },
}

impl ArrayGeometry {
    /// Start on the face and direction (probe frame) of the scanline at fraction `f` (0..1) of the array.
    pub fn scanline(&self, f: f64) -> (Point3<f64>, Vector3<f64>) {
        match *self {
            ArrayGeometry::Linear { aperture_m } => {
                (Point3::new((f - 0.5) * aperture_m, 0.0, 0.0), Vector3::z())
            }
            ArrayGeometry::Convex {
                radius_m,
                sector_deg,
            } => {
                let th = (f - 0.5) * sector_deg.to_radians();
                let dir = Vector3::new(th.sin(), 0.0, th.cos());
                (Point3::new(0.0, 0.0, -radius_m) + dir * radius_m, dir)
            }
        }
    }

    /// Array fraction and depth along the beam below the face of a point in the image plane (its
    /// elevation y ignored): the inverse of [`ArrayGeometry::scanline`].
    pub fn beam_coords(&self, p: &Point3<f64>) -> (f64, f64) {
        match *self {
            ArrayGeometry::Linear { aperture_m } => (p.x / aperture_m + 0.5, p.z),
            ArrayGeometry::Convex {
                radius_m,
                sector_deg,
            } => {
                let th = p.x.atan2(p.z + radius_m);
                (
                    th / sector_deg.to_radians() + 0.5,
                    p.x.hypot(p.z + radius_m) - radius_m,
                )
            }
        }
    }

    /// Spacing of `scanlines` scanlines at `depth_m` below the face (m).
    fn line_spacing_m(&self, scanlines: usize, depth_m: f64) -> f64 {
        match *self {
            ArrayGeometry::Linear { aperture_m } => aperture_m / scanlines as f64,
            ArrayGeometry::Convex {
                radius_m,
                sector_deg,
            } => (radius_m + depth_m) * sector_deg.to_radians() / scanlines as f64,
        }
    }
}

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ImagingConfig {
    pub geometry: ArrayGeometry,
    pub width_px: usize,
    pub height_px: usize,
    /// Imaging depth below the face (m).
    pub depth_m: f64,
    pub frequency_hz: f64,
    pub scanlines: usize,
    pub samples_per_line: usize,
    pub dynamic_range_db: f64,
    /// The pulse, the receive aperture and the elevation lens: they set the PSF ([`crate::psf`]).
    pub beam: Beam,
    /// Time-gain compensation: the attenuation it undoes (dB/cm/MHz, round trip).
    pub tgc_db_per_cm_mhz: f64,
    /// Depth over which the probe's press decays into the tissue (m).
    pub compression_decay_m: f64,
    /// Amplitude mapped to white (0 dB).
    pub reference_amplitude: f64,
    /// Weight of interface reflections against speckle, for samples `INTERFACE_REFERENCE_SAMPLE_M`
    /// apart (an interface is one impulse of the line: its height scales inversely with the sample
    /// spacing so that the blurred echo does not depend on the sampling).
    pub interface_gain: f64,
    /// Gel gap over which an element not touching the skin still couples, fading linearly (m).
    pub gel_gap_m: f64,
}

impl Default for ImagingConfig {
    fn default() -> Self {
        Self::linear()
    }
}

impl ImagingConfig {
    /// The linear probe (L11-5-like): 38 mm aperture, 40 mm depth, 7.5 MHz.
    pub fn linear() -> Self {
        Self {
            geometry: ArrayGeometry::Linear { aperture_m: 0.038 },
            width_px: 256,
            height_px: 256,
            depth_m: 0.040,
            frequency_hz: 7.5e6,
            scanlines: 128,
            samples_per_line: 192,
            dynamic_range_db: 55.0,
            beam: Beam::linear(),
            tgc_db_per_cm_mhz: 0.6,
            compression_decay_m: 0.015,
            reference_amplitude: 1.0,
            interface_gain: 30.0,
            gel_gap_m: 0.001,
        }
    }

    /// The curvilinear probe (C5-2-like): 75 degree sector from a 49.6 mm radius face, 15 cm depth, 3.5 MHz.
    /// The PSF widens with the wavelength and the depth.
    pub fn curvilinear() -> Self {
        Self {
            geometry: ArrayGeometry::Convex {
                radius_m: 0.0496,
                sector_deg: 75.0,
            },
            depth_m: 0.15,
            frequency_hz: 3.5e6,
            samples_per_line: 256,
            dynamic_range_db: 60.0,
            beam: Beam::convex(),
            tgc_db_per_cm_mhz: 0.6,
            compression_decay_m: 0.03,
            gel_gap_m: 0.003,
            ..Self::linear()
        }
    }

    /// The imaging of a probe: its face decides the geometry, its centre frequency the frequency.
    pub fn for_probe(probe: &ProbeSpec) -> Self {
        let base = match probe.face {
            ProbeFace::Linear { aperture_m, .. } => Self {
                geometry: ArrayGeometry::Linear { aperture_m },
                ..Self::linear()
            },
            ProbeFace::Curvilinear {
                radius_m,
                sector_deg,
                ..
            } => Self {
                geometry: ArrayGeometry::Convex {
                    radius_m,
                    sector_deg,
                },
                ..Self::curvilinear()
            },
        };
        Self {
            frequency_hz: probe.centre_frequency_hz,
            ..base
        }
    }

    /// Output grid in the probe's x-z plane: the centre line's x, the top row's z, and the size of a
    /// pixel along x and z (m). Linear images fill the grid; convex ones keep square pixels and centre
    /// the sector.
    fn grid(&self) -> (f64, f64, f64) {
        let (w, h) = (self.width_px as f64, self.height_px as f64);
        match self.geometry {
            ArrayGeometry::Linear { aperture_m } => (0.0, aperture_m / w, self.depth_m / h),
            ArrayGeometry::Convex {
                radius_m,
                sector_deg,
            } => {
                let half = sector_deg.to_radians() / 2.0;
                let z0 = -radius_m * (1.0 - half.cos());
                let width = 2.0 * (radius_m + self.depth_m) * half.sin();
                let s = (width / w).max((self.depth_m - z0) / h);
                (z0, s, s)
            }
        }
    }

    /// Continuous pixel coordinates (u right, v down; pixel centres at +0.5) of a point in the probe's
    /// x-z plane.
    pub fn pixel_of(&self, p_probe: &Point3<f64>) -> [f64; 2] {
        let (z0, sx, sz) = self.grid();
        [
            p_probe.x / sx + self.width_px as f64 / 2.0,
            (p_probe.z - z0) / sz,
        ]
    }

    /// The probe-frame point (in the x-z image plane) at the centre of pixel (u, v): the inverse of
    /// [`ImagingConfig::pixel_of`].
    pub fn pixel_point(&self, u: usize, v: usize) -> Point3<f64> {
        let (z0, sx, sz) = self.grid();
        Point3::new(
            (u as f64 + 0.5 - self.width_px as f64 / 2.0) * sx,
            0.0,
            z0 + (v as f64 + 0.5) * sz,
        )
    }

    /// Whether a probe-frame point of the image plane lies in the scanned region (within the array's
    /// lines and the imaging depth).
    pub fn in_scan(&self, p_probe: &Point3<f64>) -> bool {
        let (f, depth) = self.geometry.beam_coords(p_probe);
        (0.0..=1.0).contains(&f) && (0.0..=self.depth_m).contains(&depth)
    }

    /// The slice's thickness across the image plane (m): the elevation beam's full width at half
    /// maximum at half the imaging depth (what a frame's pixel stands for in 3-D reconstruction).
    pub fn slice_thickness_m(&self) -> f64 {
        crate::psf::FWHM_PER_SIGMA
            * self
                .beam
                .elevation_sigma_m(self.frequency_hz, 0.5 * self.depth_m)
    }

    /// Pixels per mm along u and v.
    pub fn px_per_mm(&self) -> [f64; 2] {
        let (_, sx, sz) = self.grid();
        [1e-3 / sx, 1e-3 / sz]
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

/// Bilinear source of one output pixel in the (scanline, sample) envelope, and its nearest sample for
/// the label map; `None` outside the scanned region.
#[derive(Clone, Copy, Debug)]
struct PixelTaps {
    index: [u32; 4],
    weight: [f32; 4],
    nearest: u32,
}

/// An [`ImagingConfig`] with everything that depends only on it computed once: depth tables, PSF
/// kernels, the grey-level thresholds of the log compression, and the scan-conversion taps.
#[derive(Clone, Debug)]
pub struct BmodeRenderer {
    pub config: ImagingConfig,
    /// Per scanline: start on the face and direction (probe frame), and fraction along the array.
    lines: Vec<(Point3<f64>, Vector3<f64>, f64)>,
    tgc: Vec<f64>,
    decay: Vec<f64>,
    kernel_axial: Vec<f64>,
    /// Per sample: the lateral kernels (in scanlines), the beam's lateral width (m), and the distance
    /// between scanlines (m).
    lateral: DepthKernels,
    lateral_sigma_m: Vec<f64>,
    line_spacing_m: Vec<f64>,
    /// The scatterer lattice's spacing ([`lattice_spacing_m`]).
    lattice_m: f64,
    grey: GreyMap,
    taps: Vec<Option<PixelTaps>>,
}

impl BmodeRenderer {
    pub fn new(config: ImagingConfig) -> Self {
        let c = &config;
        let (nl, ns) = (c.scanlines, c.samples_per_line);
        let dz = c.depth_m / ns as f64;
        let f_mhz = c.frequency_hz / 1e6;
        let lines = (0..nl)
            .map(|i| {
                let f = (i as f64 + 0.5) / nl as f64;
                let (o, d) = c.geometry.scanline(f);
                (o, d, f)
            })
            .collect();
        let tgc = (0..ns)
            .map(|k| {
                (2.0 * c.tgc_db_per_cm_mhz * NP_PER_DB * f_mhz * (k as f64 + 0.5) * dz * 100.0)
                    .exp()
            })
            .collect();
        let decay = (0..ns)
            .map(|k| (-(k as f64 + 0.5) * dz / c.compression_decay_m).exp())
            .collect();
        let depth = |k: usize| (k as f64 + 0.5) * dz;
        let line_spacing_m: Vec<f64> = (0..ns)
            .map(|k| c.geometry.line_spacing_m(nl, depth(k)))
            .collect();
        // The beam's width as the scanlines can carry it (see `MIN_LATERAL_SIGMA_LINES`).
        let lateral_sigma_m: Vec<f64> = (0..ns)
            .map(|k| {
                c.beam
                    .lateral_sigma_m(c.frequency_hz, depth(k))
                    .max(MIN_LATERAL_SIGMA_LINES * line_spacing_m[k])
            })
            .collect();
        let lateral = DepthKernels::new(
            &(0..ns)
                .map(|k| lateral_sigma_m[k] / line_spacing_m[k])
                .collect::<Vec<_>>(),
        );
        let thresholds: Vec<f64> = (1..=255)
            .map(|q| {
                c.reference_amplitude
                    * 10f64.powf(c.dynamic_range_db * (f64::from(q) / 255.0 - 1.0) / 20.0)
            })
            .collect();
        let (w, h) = (c.width_px, c.height_px);
        let mut taps = Vec::with_capacity(w * h);
        for v in 0..h {
            for u in 0..w {
                let p = c.pixel_point(u, v);
                if !c.in_scan(&p) {
                    taps.push(None);
                    continue;
                }
                let (f, depth) = c.geometry.beam_coords(&p);
                let li = (f * nl as f64 - 0.5).clamp(0.0, (nl - 1) as f64);
                let ki = (depth / dz - 0.5).clamp(0.0, (ns - 1) as f64);
                let (l0, k0) = (li.floor() as usize, ki.floor() as usize);
                let (l1, k1) = ((l0 + 1).min(nl - 1), (k0 + 1).min(ns - 1));
                let (tl, tk) = ((li - l0 as f64) as f32, (ki - k0 as f64) as f32);
                let at = |l: usize, k: usize| (l * ns + k) as u32;
                taps.push(Some(PixelTaps {
                    index: [at(l0, k0), at(l1, k0), at(l0, k1), at(l1, k1)],
                    weight: [
                        (1.0 - tl) * (1.0 - tk),
                        tl * (1.0 - tk),
                        (1.0 - tl) * tk,
                        tl * tk,
                    ],
                    nearest: at(li.round() as usize, ki.round() as usize),
                }));
            }
        }
        Self {
            lines,
            tgc,
            decay,
            kernel_axial: gaussian_kernel(c.beam.axial_sigma_m(c.frequency_hz) / dz),
            lateral,
            lateral_sigma_m,
            line_spacing_m,
            lattice_m: lattice_spacing_m(dz, c.geometry.line_spacing_m(nl, 0.0)),
            grey: GreyMap::new(thresholds),
            taps,
            config,
        }
    }

    /// The grey level of an envelope amplitude: `255 (dB + range) / range`, clamped.
    #[inline]
    fn grey(&self, amplitude: f64) -> u8 {
        self.grey.grey(amplitude)
    }

    /// Renders one frame of `anatomy` seen from `view`.
    pub fn render(
        &self,
        anatomy: &PatientAnatomy,
        scatter: &ScatterField,
        view: &ProbeView,
    ) -> UltrasoundFrame {
        with_scratch(|scratch| self.render_with(anatomy, scatter, view, scratch))
    }

    /// [`BmodeRenderer::render`] with this thread's reusable buffers (no fresh pages per frame).
    fn render_with(
        &self,
        anatomy: &PatientAnatomy,
        scatter: &ScatterField,
        view: &ProbeView,
        scratch: &mut Scratch,
    ) -> UltrasoundFrame {
        let c = &self.config;
        let frame = &anatomy.frame(&AnatomyState {
            time_s: view.time_s,
            pressing_force_n: view.pressing_force_n,
        });
        let (couple, press) = &coupling(view, c.scanlines, c.gel_gap_m);
        self.form_envelope(anatomy, frame, scatter, view, couple, press, scratch);
        let (env, labels_raw) = (&scratch.rf_i, &scratch.labels_raw);
        // Scan conversion and log compression.
        let (w, h) = (c.width_px, c.height_px);
        let mut pixels = vec![0u8; w * h];
        let mut labels = vec![0u8; w * h];
        // Row by row in parallel; the label counts are integers, summed exactly in any order.
        let (label_pixels, inside) = pixels
            .par_chunks_exact_mut(w)
            .zip(labels.par_chunks_exact_mut(w))
            .zip(self.taps.par_chunks_exact(w))
            .with_min_len(ROWS_PER_TASK)
            .map(|((row_pixels, row_labels), row_taps)| {
                let mut label_pixels = [0usize; Label::COUNT];
                let mut inside = 0usize;
                for ((p, l), taps) in row_pixels.iter_mut().zip(row_labels).zip(row_taps) {
                    let Some(t) = taps else { continue };
                    let a: f64 = t
                        .index
                        .iter()
                        .zip(&t.weight)
                        .map(|(i, w)| env[*i as usize] * f64::from(*w))
                        .sum();
                    *p = self.grey(a);
                    *l = labels_raw[t.nearest as usize];
                    label_pixels[*l as usize] += 1;
                    inside += 1;
                }
                (label_pixels, inside)
            })
            .reduce(
                || ([0usize; Label::COUNT], 0usize),
                |(mut a, n), (b, m)| {
                    for (x, y) in a.iter_mut().zip(b) {
                        *x += y;
                    }
                    (a, n + m)
                },
            );
        let label_share: Vec<f64> = label_pixels
            .iter()
            .map(|n| *n as f64 / inside.max(1) as f64)
            .collect();
        let truth = frame_truth(c, anatomy, frame, view, couple, press, label_share);
        UltrasoundFrame {
            width: w,
            height: h,
            pixels,
            labels,
            truth,
        }
    }

    /// The envelope of one frame before log compression and scan conversion (TGC applied), scanline-major
    /// (`scanlines x samples_per_line`), with the label of each sample: for checks of the image
    /// formation (speckle statistics, the PSF).
    pub fn envelope(
        &self,
        anatomy: &PatientAnatomy,
        scatter: &ScatterField,
        view: &ProbeView,
    ) -> (Vec<f64>, Vec<u8>) {
        let c = &self.config;
        let frame = &anatomy.frame(&AnatomyState {
            time_s: view.time_s,
            pressing_force_n: view.pressing_force_n,
        });
        let (couple, press) = &coupling(view, c.scanlines, c.gel_gap_m);
        with_scratch(|scratch| {
            self.form_envelope(anatomy, frame, scatter, view, couple, press, scratch);
            (scratch.rf_i.clone(), scratch.labels_raw.clone())
        })
    }

    /// The envelope (TGC applied) into `scratch.rf_i` and the sample labels into `scratch.labels_raw`.
    #[allow(
        clippy::too_many_arguments,
        reason = "the frame's inputs, computed once by the caller"
    )]
    fn form_envelope(
        &self,
        anatomy: &PatientAnatomy,
        frame: &crate::anatomy::AnatomyFrame,
        scatter: &ScatterField,
        view: &ProbeView,
        couple: &[f64],
        press: &[f64],
        scratch: &mut Scratch,
    ) {
        let c = &self.config;
        let (nl, ns) = (c.scanlines, c.samples_per_line);
        let dz = c.depth_m / ns as f64;
        let f_mhz = c.frequency_hz / 1e6;
        let array_world = view.world_from_probe.rotation * Vector3::x();
        let lattice_per_m = 1.0 / self.lattice_m;
        let Scratch {
            rf_i,
            rf_q,
            labels_raw,
            tmp,
            interfaces,
        } = scratch;
        // Every entry is written below.
        rf_i.resize(nl * ns, 0.0);
        rf_q.resize(nl * ns, 0.0);
        labels_raw.resize(nl * ns, Label::Background as u8);
        tmp.resize(nl * ns, 0.0);
        interfaces.resize_with(nl, Vec::new);
        let interface_gain = c.interface_gain * INTERFACE_REFERENCE_SAMPLE_M / dz;
        // One scanline: its samples' echoes, labels and interfaces. The lines are independent (each has its
        // own caches), so they are formed in parallel on rayon's pool; a line's arithmetic does not depend
        // on which thread forms it, so the frame is the same bit for bit on any number of threads.
        let form_line = |i: usize,
                         line_i: &mut [f64],
                         line_q: &mut [f64],
                         line_labels: &mut [u8],
                         line_interfaces: &mut Vec<Interface>| {
            let (start, dir, _) = &self.lines[i];
            let origin = view.world_from_probe * start;
            let beam = view.world_from_probe.rotation * dir;
            line_interfaces.clear();
            let mut transmit = 1.0;
            let mut prev = Tissue::Gel;
            let mut acoustics = prev.acoustics();
            let mut scattering = Scattering::of(&acoustics);
            let mut step_loss = 1.0;
            let mut behind_rib = false;
            let mut echo_cache = EchoCache::default();
            let mut last_point = origin;
            let mut lookups = AnatomyCache::default();
            let press_decay = (-press[i] / c.compression_decay_m).exp();
            // exp(-zeta / L) = e^(-z / L) e^(-press / L) e^(x) with x = press e^(-press / L) e^(-z / L) / L:
            // the first two factors from tables, one exp per sample (a 13-term series was slower: its
            // chain of dependent multiplications stalls the loop).
            let x_scale = press[i] * press_decay / c.compression_decay_m;
            for k in 0..ns {
                let z = (k as f64 + 0.5) * dz;
                // Tissue at original depth zeta below the skin is pushed u = press e^(-zeta / L) deeper,
                // and is seen at z = zeta + u - press; one fixed-point step from zeta = z + press inverts
                // that (the map contracts while press < L). Layers near the face thin, deep structures
                // come closer. zeta = z + press (1 - e^(-z / L) e^(-press / L)).
                let shift =
                    press[i] * self.decay[k] * press_decay * (x_scale * self.decay[k]).exp();
                let p_tissue = origin + beam * (z - shift);
                let (tissue, mut label) = anatomy.tissue_at(&p_tissue, frame, &mut lookups);
                let p_last = std::mem::replace(&mut last_point, p_tissue);
                if matches!(label, Label::RibTransverse) {
                    label = anatomy.torso.rib_label(p_tissue.y, &array_world);
                    behind_rib |= tissue == Tissue::Bone;
                } else if behind_rib {
                    label = Label::RibShadow;
                }
                line_labels[k] = label as u8;
                if tissue != prev {
                    let a = tissue.acoustics();
                    let (z1, z2) = (acoustics.impedance_mrayl, a.impedance_mrayl);
                    let r = ((z1 - z2) / (z1 + z2)).powi(2);
                    // Where between the last sample and this one the tissue changes (bisection to an
                    // eighth of a sample), so that an oblique interface moves smoothly across the lines.
                    let mut at = k as f64;
                    if k > 0 {
                        let (mut lo, mut hi) = (0.0, 1.0);
                        for _ in 0..INTERFACE_BISECTIONS {
                            let mid = 0.5 * (lo + hi);
                            let q = p_last + (p_tissue - p_last) * mid;
                            if anatomy.tissue_at(&q, frame, &mut lookups).0 == tissue {
                                hi = mid;
                            } else {
                                lo = mid;
                            }
                        }
                        at = (k - 1) as f64 + 0.5 * (lo + hi);
                    }
                    line_interfaces.push(Interface {
                        at,
                        amplitude: transmit * r * interface_gain * couple[i],
                        from: prev,
                        to: tissue,
                    });
                    transmit *= 1.0 - r;
                    prev = tissue;
                    acoustics = a;
                    scattering = Scattering::of(&a);
                    // Round-trip attenuation over one sample in this tissue.
                    step_loss =
                        (-2.0 * a.attenuation_db_per_cm_mhz * NP_PER_DB * f_mhz * dz * 100.0).exp();
                }
                // The scatterers of the slice's centre plane (see `crate::psf` on the elevation).
                let (echo_i, echo_q) =
                    scatter.echo(&(p_tissue * lattice_per_m), &scattering, &mut echo_cache);
                let gain = transmit * couple[i];
                line_i[k] = echo_i * gain;
                line_q[k] = echo_q * gain;
                transmit *= step_loss;
            }
        };
        rf_i.par_chunks_mut(ns)
            .zip(rf_q.par_chunks_mut(ns))
            .zip(labels_raw.par_chunks_mut(ns))
            .zip(interfaces.par_iter_mut())
            .enumerate()
            .with_min_len(LINES_PER_TASK)
            .for_each(|(i, (((line_i, line_q), line_labels), line_interfaces))| {
                form_line(i, line_i, line_q, line_labels, line_interfaces)
            });
        // Interfaces: specular echoes weighed by their incidence angle and spread by the beam's width.
        add_interface_echoes(
            interfaces,
            ns,
            dz,
            |k| self.line_spacing_m[k],
            |k| self.lateral_sigma_m[k],
            rf_i,
        );
        // PSF: the pulse along each scanline, the depth-dependent beam across them, on the in-phase and
        // quadrature fields; then the envelope and TGC (into the in-phase buffer).
        for field in [&mut *rf_i, &mut *rf_q] {
            blur_axial(field, tmp, ns, &self.kernel_axial);
            blur_lateral(tmp, field, nl, ns, &self.lateral);
        }
        rf_i.par_chunks_exact_mut(ns)
            .zip(rf_q.par_chunks_exact(ns))
            .with_min_len(LINES_PER_TASK)
            .for_each(|(line_i, line_q)| {
                for ((i, q), tgc) in line_i.iter_mut().zip(line_q).zip(&self.tgc) {
                    *i = (*i * *i + q * q).sqrt() * tgc;
                }
            });
    }
}

const NP_PER_DB: f64 = 1.0 / 8.686;

/// Scanlines a task of the parallel envelope formation takes at least (a few tasks per thread).
const LINES_PER_TASK: usize = 16;

/// Image rows a task of the parallel scan conversion takes at least.
const ROWS_PER_TASK: usize = 32;

/// Bisection steps that place an interface between two samples (to 1/8 of a sample).
const INTERFACE_BISECTIONS: usize = 3;

/// Sample spacing at which `interface_gain` applies as it stands (m): 40 mm over 256 samples.
pub const INTERFACE_REFERENCE_SAMPLE_M: f64 = 0.040 / 256.0;

/// Top mantissa bits of an amplitude that pick its bucket in [`GreyMap`].
const GREY_MANTISSA_BITS: u32 = 7;

/// Log compression without a logarithm: the grey level is the number of thresholds (amplitudes where
/// the level steps up, geometric) at or below the amplitude. Buckets of the amplitude's exponent and top
/// mantissa bits hold the count at their lower edge; the few thresholds inside a bucket are compared.
#[derive(Clone, Debug)]
struct GreyMap {
    thresholds: Vec<f64>,
    first_key: u64,
    counts: Vec<u8>,
}

impl GreyMap {
    fn new(thresholds: Vec<f64>) -> Self {
        let key = |a: f64| a.to_bits() >> (52 - GREY_MANTISSA_BITS);
        let first_key = key(thresholds[0]);
        let last_key = key(thresholds[thresholds.len() - 1]);
        let counts = (first_key..=last_key)
            .map(|k| {
                let low = f64::from_bits(k << (52 - GREY_MANTISSA_BITS));
                thresholds.partition_point(|t| *t <= low) as u8
            })
            .collect();
        Self {
            thresholds,
            first_key,
            counts,
        }
    }

    #[inline]
    fn grey(&self, a: f64) -> u8 {
        if !(a >= self.thresholds[0]) {
            return 0;
        }
        let bucket = ((a.to_bits() >> (52 - GREY_MANTISSA_BITS)) - self.first_key) as usize;
        let Some(&count) = self.counts.get(bucket) else {
            return self.thresholds.len() as u8;
        };
        let mut g = count as usize;
        while g < self.thresholds.len() && a >= self.thresholds[g] {
            g += 1;
        }
        g as u8
    }
}

/// Per-scanline coupling (0..1) and press depth (m), from the face elements in contact.
fn coupling(view: &ProbeView, scanlines: usize, gel_gap_m: f64) -> (Vec<f64>, Vec<f64>) {
    let lanes = view
        .face
        .iter()
        .map(|e| e.lateral_index)
        .max()
        .map_or(1, |m| m + 1);
    let mut touch = vec![0.0; lanes];
    let mut press = vec![0.0; lanes];
    let mut count = vec![0.0; lanes];
    let mut pressed = vec![0.0; lanes];
    for (e, c) in view.face.iter().zip(&view.contact.elements) {
        count[e.lateral_index] += 1.0;
        if c.in_contact {
            touch[e.lateral_index] += 1.0;
            pressed[e.lateral_index] += 1.0;
            press[e.lateral_index] += c.penetration_m;
        } else if c.gap_m.is_finite() && gel_gap_m > 0.0 {
            // A thin gel layer still carries sound, less the thicker it is.
            touch[e.lateral_index] += (1.0 - c.gap_m / gel_gap_m).clamp(0.0, 1.0);
        }
    }
    let lane_at = |f: f64| ((f * lanes as f64).floor().max(0.0) as usize).min(lanes - 1);
    let mut couple = Vec::with_capacity(scanlines);
    let mut depth = Vec::with_capacity(scanlines);
    for i in 0..scanlines {
        let l = lane_at((i as f64 + 0.5) / scanlines as f64);
        let n: f64 = count[l];
        couple.push(if n > 0.0 { touch[l] / n } else { 0.0 });
        depth.push(if pressed[l] > 0.0 {
            press[l] / pressed[l]
        } else {
            0.0
        });
    }
    (couple, depth)
}

/// Buffers one render needs, kept per thread between frames.
#[derive(Default)]
struct Scratch {
    rf_i: Vec<f64>,
    rf_q: Vec<f64>,
    labels_raw: Vec<u8>,
    tmp: Vec<f64>,
    interfaces: Vec<Vec<Interface>>,
}

thread_local! {
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::default();
}

/// Runs `f` with this thread's reusable buffers, taken out for the render and put back after (never
/// borrowed across it): while a render waits for its scanlines, rayon may run another render on the
/// same thread (work stealing), which then starts from empty buffers instead of finding them in use.
fn with_scratch<R>(f: impl FnOnce(&mut Scratch) -> R) -> R {
    let mut scratch = SCRATCH.take();
    let out = f(&mut scratch);
    SCRATCH.set(scratch);
    out
}

/// Convolves each scanline of `field` with `k` along depth into `out` (zero beyond the ends).
fn blur_axial(field: &[f64], out: &mut [f64], ns: usize, k: &[f64]) {
    let h = k.len() / 2;
    let blur_line = |(line, dst): (&[f64], &mut [f64])| {
        for (kk, d) in dst.iter_mut().enumerate() {
            if kk >= h && kk + h < ns {
                // Interior: the whole kernel over the line, no bounds to check.
                *d = line[kk - h..=kk + h]
                    .iter()
                    .zip(k)
                    .map(|(v, w)| v * w)
                    .sum();
            } else {
                *d = k
                    .iter()
                    .enumerate()
                    .filter_map(|(j, w)| {
                        let s = (kk + j).checked_sub(h)?;
                        line.get(s).map(|v| v * w)
                    })
                    .sum();
            }
        }
    };
    // Line by line in parallel: each output sample is one line's sum, in the same order on any thread.
    field
        .par_chunks_exact(ns)
        .zip(out.par_chunks_exact_mut(ns))
        .with_min_len(LINES_PER_TASK)
        .for_each(blur_line);
}

/// Convolves `field` across its `nl` scanlines with the depth-dependent kernels `k` into `out`.
fn blur_lateral(field: &[f64], out: &mut [f64], nl: usize, ns: usize, k: &DepthKernels) {
    let h = k.radius as i64;
    // Output line by output line in parallel (the same sums in the same order on any thread).
    out.par_chunks_exact_mut(ns)
        .enumerate()
        .with_min_len(LINES_PER_TASK)
        .for_each(|(i, dst)| {
            dst.fill(0.0);
            for j in 0..=2 * k.radius {
                let ii = i as i64 + j as i64 - h;
                if !(0..nl as i64).contains(&ii) {
                    continue;
                }
                let src = &field[ii as usize * ns..(ii as usize + 1) * ns];
                for ((d, s), w) in dst.iter_mut().zip(src).zip(k.tap(j)) {
                    *d += w * s;
                }
            }
        });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beam_coordinates_invert_the_scanline_geometry() {
        for config in [ImagingConfig::linear(), ImagingConfig::curvilinear()] {
            for f in [0.0, 0.1, 0.5, 0.93, 1.0] {
                for depth in [0.0, 0.01, config.depth_m] {
                    let (start, dir) = config.geometry.scanline(f);
                    let (f2, d2) = config.geometry.beam_coords(&(start + dir * depth));
                    assert!((f - f2).abs() < 1e-12 && (depth - d2).abs() < 1e-12);
                }
            }
        }
    }

    #[test]
    fn grey_levels_follow_the_log_compression() {
        let r = BmodeRenderer::new(ImagingConfig::linear());
        let c = &r.config;
        for q in 0..255 {
            let t = r.grey.thresholds[q];
            assert_eq!(r.grey(t), q as u8 + 1);
            assert_eq!(r.grey(t * (1.0 - 1e-12)), q as u8);
        }
        for a in [0.0, 1e-6, 1e-3, 0.01, 0.1, 0.5, 1.0, 3.0] {
            let db = 20.0 * (a / c.reference_amplitude).log10();
            let expected =
                (255.0 * ((db + c.dynamic_range_db) / c.dynamic_range_db).clamp(0.0, 1.0)) as i32;
            assert!((i32::from(r.grey(a)) - expected).abs() <= 1, "{a}");
        }
    }

    /// The linear probe's envelope of a uniform phantom of `tissue` at the carotid-low pose, with the
    /// renderer, normalised by each depth's mean over the scanlines (the depth trend of attenuation and
    /// TGC removed).
    fn phantom_envelope(tissue: Tissue, seed: u64) -> (BmodeRenderer, Vec<f64>) {
        let (r, env) = phantom_scan(
            |subject| PatientAnatomy::uniform_phantom(subject, tissue),
            seed,
        );
        let (nl, ns) = (r.config.scanlines, r.config.samples_per_line);
        let mut out = env.clone();
        for k in 0..ns {
            let mean = (0..nl).map(|i| env[i * ns + k]).sum::<f64>() / nl as f64;
            for i in 0..nl {
                out[i * ns + k] = env[i * ns + k] / mean;
            }
        }
        (r, out)
    }

    /// The linear probe's envelope of the anatomy `make` builds, at the carotid-low pose.
    fn phantom_scan(
        make: impl Fn(&sono_sim::subject::Subject) -> PatientAnatomy,
        seed: u64,
    ) -> (BmodeRenderer, Vec<f64>) {
        use sono_sim::patient::body::PatientBody;
        let subject =
            sono_sim::subject::Subject::load(&sono_sim::assets::subject("default")).unwrap();
        let body = PatientBody::from_subject(&subject);
        let probe = ProbeSpec::load(&sono_sim::assets::probe("linear_l11_5")).unwrap();
        let face = probe.face_elements();
        let v = crate::views::named_view(&subject, &body, "carotid-low")
            .unwrap()
            .place(&face, &body);
        let r = BmodeRenderer::new(ImagingConfig::for_probe(&probe));
        let (env, _) = r.envelope(
            &make(&subject),
            &ScatterField { seed },
            &ProbeView {
                world_from_probe: &v.world_from_probe,
                face: &face,
                contact: &v.contact,
                time_s: 0.0,
                pressing_force_n: v.pressing_force_n,
            },
        );
        (r, env)
    }

    /// Lag (fractional, in steps) at which the normalised autocovariance of `x` first falls to 1/2.
    fn half_lag(pairs: &dyn Fn(usize) -> Vec<(f64, f64)>) -> f64 {
        let cov = |lag: usize| {
            let p = pairs(lag);
            let n = p.len() as f64;
            let (ma, mb) = (
                p.iter().map(|x| x.0).sum::<f64>() / n,
                p.iter().map(|x| x.1).sum::<f64>() / n,
            );
            p.iter().map(|(a, b)| (a - ma) * (b - mb)).sum::<f64>() / n
        };
        let c0 = cov(0);
        let mut prev = 1.0;
        for lag in 1..20 {
            let c = cov(lag) / c0;
            if c <= 0.5 {
                return (lag - 1) as f64 + (prev - 0.5) / (prev - c);
            }
            prev = c;
        }
        f64::INFINITY
    }

    #[test]
    fn phantom_speckle_is_rayleigh_with_the_grain_of_the_psf() {
        // Two depth bands of the 40 mm linear image: near (6-12 mm) and deep (26-34 mm).
        let (r, env) = phantom_envelope(Tissue::Muscle, 5);
        let c = &r.config;
        let (nl, ns) = (c.scanlines, c.samples_per_line);
        let dz = c.depth_m / ns as f64;
        let lines = 8..nl - 8;
        for (lo_m, hi_m) in [(0.006, 0.012), (0.026, 0.034)] {
            let ks = ((lo_m / dz) as usize)..((hi_m / dz) as usize);
            let values: Vec<f64> = lines
                .clone()
                .flat_map(|i| ks.clone().map(move |k| (i, k)))
                .map(|(i, k)| env[i * ns + k])
                .collect();
            let n = values.len() as f64;
            let mean = values.iter().sum::<f64>() / n;
            let sd = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
            let snr = mean / sd;
            // Intensity autocovariance widths, along the beam and across the lines.
            let intensity = |i: usize, k: usize| env[i * ns + k].powi(2);
            let axial = half_lag(&|lag| {
                lines
                    .clone()
                    .flat_map(|i| ks.clone().map(move |k| (i, k)))
                    .map(|(i, k)| (intensity(i, k), intensity(i, k + lag)))
                    .collect()
            });
            let lateral = half_lag(&|lag| {
                lines
                    .clone()
                    .filter(|i| i + lag < nl)
                    .flat_map(|i| ks.clone().map(move |k| (i, k)))
                    .map(|(i, k)| (intensity(i, k), intensity(i + lag, k)))
                    .collect()
            });
            // For speckle through a Gaussian PSF of standard deviation sigma, the intensity's
            // autocovariance is exp(-d^2 / 2 sigma^2): it halves at d = sigma sqrt(2 ln 2). The system's
            // PSF is the pulse and the beam (as the grid carries them) on the scatterer lattice's
            // interpolation: a hat of one lattice spacing h each side, of standard deviation h / sqrt(6).
            let k_mid = (ks.start + ks.end) / 2;
            let half = (2.0 * std::f64::consts::LN_2).sqrt();
            let hat_m = r.lattice_m / 6f64.sqrt();
            let sigma_ax = (c.beam.axial_sigma_m(c.frequency_hz) / dz)
                .max(crate::psf::MIN_SIGMA_SAMPLES)
                .hypot(hat_m / dz);
            let sigma_lat = r.lateral_sigma_m[k_mid].hypot(hat_m) / r.line_spacing_m[k_mid];
            let (want_ax, want_lat) = (sigma_ax * half, sigma_lat * half);
            eprintln!(
                "{:.0}-{:.0} mm: envelope SNR {snr:.2}; intensity autocovariance halves at {axial:.2} samples axially (PSF {want_ax:.2}), {lateral:.2} lines laterally (PSF {want_lat:.2})",
                lo_m * 1e3,
                hi_m * 1e3
            );
            // Rayleigh: mean / sd = sqrt(pi / (4 - pi)) = 1.91.
            assert!((snr - 1.91).abs() < 0.15, "envelope SNR {snr:.3}");
            assert!(
                (axial / want_ax - 1.0).abs() < 0.25,
                "axial {axial:.2} vs {want_ax:.2}"
            );
            assert!(
                (lateral / want_lat - 1.0).abs() < 0.25,
                "lateral {lateral:.2} vs {want_lat:.2}"
            );
        }
    }

    #[test]
    fn an_oblique_interface_is_a_continuous_echo_not_a_comb() {
        // Blood (no speckle) over air (a mirror, nothing behind it), the plane inclined 25 degrees to the array, 15 mm deep under
        // the probe's centre.
        let subject =
            sono_sim::subject::Subject::load(&sono_sim::assets::subject("default")).unwrap();
        let body = sono_sim::patient::body::PatientBody::from_subject(&subject);
        let probe = ProbeSpec::load(&sono_sim::assets::probe("linear_l11_5")).unwrap();
        let v = crate::views::named_view(&subject, &body, "carotid-low")
            .unwrap()
            .place(&probe.face_elements(), &body);
        let tilt = 25f64.to_radians();
        let normal_probe = Vector3::new(-tilt.sin(), 0.0, tilt.cos());
        let phantom = crate::anatomy::Phantom {
            upper: Tissue::Blood,
            lower: Tissue::Air,
            point_m: v.world_from_probe * Point3::new(0.0, 0.0, 0.015),
            normal: v.world_from_probe.rotation * normal_probe,
        };
        let (r, env) = phantom_scan(|s| PatientAnatomy::phantom(s, phantom), 2);
        let c = &r.config;
        let (nl, ns) = (c.scanlines, c.samples_per_line);
        // Each scanline's profile over the interface's depth range against its neighbour's, and the
        // depth of its echo (the profile's centroid: nothing but the echo lies in the window).
        let lines = 32..nl - 32;
        let profile = |l: usize| &env[l * ns + ns / 4..l * ns + 3 * ns / 4];
        let correlations: Vec<f64> = lines
            .clone()
            .map(|i| pearson(profile(i), profile(i + 1)))
            .collect();
        let centroids: Vec<f64> = lines
            .clone()
            .map(|i| {
                let p = profile(i);
                let w: f64 = p.iter().sum();
                p.iter().enumerate().map(|(k, v)| k as f64 * v).sum::<f64>() / w
            })
            .collect();
        // Residual of the echo's depth from a straight line across the scanlines (samples).
        let n = centroids.len() as f64;
        let xs: Vec<f64> = (0..centroids.len()).map(|x| x as f64).collect();
        let (mx, my) = (
            xs.iter().sum::<f64>() / n,
            centroids.iter().sum::<f64>() / n,
        );
        let sxy: f64 = xs
            .iter()
            .zip(&centroids)
            .map(|(x, y)| (x - mx) * (y - my))
            .sum();
        let sxx: f64 = xs.iter().map(|x| (x - mx).powi(2)).sum();
        let slope = sxy / sxx;
        let rms = (xs
            .iter()
            .zip(&centroids)
            .map(|(x, y)| (y - my - slope * (x - mx)).powi(2))
            .sum::<f64>()
            / n)
            .sqrt();
        let mean = correlations.iter().sum::<f64>() / n;
        let worst = correlations.iter().copied().fold(1.0, f64::min);
        // A continuous interface through this PSF: neighbouring profiles offset by p tan(theta), each
        // sigma_z = sqrt(sigma_ax^2 + (sigma_lat tan(theta))^2) wide, correlate
        // exp(-(p tan(theta))^2 / 4 sigma_z^2).
        let k_mid = ns / 2;
        let dz = c.depth_m / ns as f64;
        let p_m = r.line_spacing_m[k_mid];
        let sigma_ax =
            (c.beam.axial_sigma_m(c.frequency_hz)).max(crate::psf::MIN_SIGMA_SAMPLES * dz);
        let sigma_z = (sigma_ax.powi(2) + (r.lateral_sigma_m[k_mid] * tilt.tan()).powi(2)).sqrt();
        let ideal = (-(p_m * tilt.tan()).powi(2) / (4.0 * sigma_z.powi(2))).exp();
        eprintln!(
            "oblique interface (25 deg): neighbouring scanlines correlate {mean:.3} on average, {worst:.3} at worst (a continuous interface through the PSF: {ideal:.3}); the echo's depth leaves a straight line by {rms:.3} samples rms at {slope:.3} samples per line"
        );
        // A staircase of whole-sample steps leaves the line by about 0.29 samples rms (uniform rounding)
        // and makes every other pair of neighbours correlate far less than the PSF allows.
        assert!(rms < 0.12, "the echo's depth steps: {rms:.3} samples rms");
        assert!(
            mean > 0.9 * ideal && worst > 0.75 * ideal,
            "{mean:.3} / {worst:.3} vs {ideal:.3}"
        );
    }

    fn pearson(a: &[f64], b: &[f64]) -> f64 {
        let n = a.len() as f64;
        let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
        let (mut ab, mut aa, mut bb) = (0.0, 0.0, 0.0);
        for (x, y) in a.iter().zip(b) {
            ab += (x - ma) * (y - mb);
            aa += (x - ma).powi(2);
            bb += (y - mb).powi(2);
        }
        ab / (aa * bb).sqrt()
    }

    #[test]
    #[ignore = "a measurement, not a check"]
    fn speckle_statistics_by_tissue() {
        for t in [
            Tissue::Muscle,
            Tissue::Fat,
            Tissue::Liver,
            Tissue::Thyroid,
            Tissue::Skin,
        ] {
            for seed in [5, 6] {
                let (r, env) = phantom_envelope(t, seed);
                let c = &r.config;
                let (nl, ns) = (c.scanlines, c.samples_per_line);
                let dz = c.depth_m / ns as f64;
                let mut out = String::new();
                for (lo, hi) in [(0.006, 0.012), (0.026, 0.034)] {
                    let v: Vec<f64> = (8..nl - 8)
                        .flat_map(|i| ((lo / dz) as usize..(hi / dz) as usize).map(move |k| (i, k)))
                        .map(|(i, k)| env[i * ns + k])
                        .collect();
                    let n = v.len() as f64;
                    let m = v.iter().sum::<f64>() / n;
                    let sd = (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n).sqrt();
                    out += &format!(" {:.2}", m / sd);
                }
                eprintln!("{t:?} seed {seed}: SNR{out}");
            }
        }
    }
}
