//! Breathing ("ballooning") detection of the abdominal system: a height map from the depth camera's
//! point cloud (voxel filter, then the mean height per cell), and the rule that the probe's height plus
//! the indentation its force causes rising above the mapped surface by more than `epsilon` means the
//! abdomen is expanded (inspiration). During inspiration the desired force rises by a set amount.
//!
//! The cloud comes from the overhead RGB-D camera (`sono_imaging::camera`); this module takes any
//! world-frame points. The paper's epsilon is garbled in the text; 2.5 mm is our default. The indentation is estimated with a
//! nominal tissue model (the robot does not know the subject's stiffness): `d = L (F / (A E_nom))^(2/3)`.
//!
//! Our addition: that estimate is off by millimetres when the real tissue or contact differs from the
//! nominal one (a convex probe presses only part of its face), which is as large as the tidal rise. So the
//! detector first watches `baseline_window_s` of contact (more than one breath) and takes the lowest
//! residual `z + d - z_map` as end-exhale; it then applies the paper's rule to the residual above it.

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Point3};
use serde::{Deserialize, Serialize};
use sono_sim::validate::{Checker, Validate};

/// Mean height per (x, y) cell of a voxel-filtered point cloud.
#[derive(Clone, Debug, PartialEq)]
pub struct CellHeightMap {
    pub cell_m: f64,
    cells: BTreeMap<(i64, i64), f64>,
}

impl CellHeightMap {
    /// Voxel filter (one centroid per `voxel_m` cube), then the mean z of the centroids in each cell.
    pub fn from_points(points: &[Point3<f64>], voxel_m: f64, cell_m: f64) -> Self {
        let key = |v: f64, s: f64| (v / s).floor() as i64;
        let mut voxels: BTreeMap<(i64, i64, i64), (Point3<f64>, u32)> = BTreeMap::new();
        for p in points {
            let e = voxels
                .entry((key(p.x, voxel_m), key(p.y, voxel_m), key(p.z, voxel_m)))
                .or_insert((Point3::origin(), 0));
            e.0 += p.coords;
            e.1 += 1;
        }
        let mut sums: BTreeMap<(i64, i64), (f64, u32)> = BTreeMap::new();
        for (sum, n) in voxels.values() {
            let c = sum / f64::from(*n);
            let e = sums
                .entry((key(c.x, cell_m), key(c.y, cell_m)))
                .or_insert((0.0, 0));
            e.0 += c.z;
            e.1 += 1;
        }
        Self {
            cell_m,
            cells: sums
                .into_iter()
                .map(|(k, (s, n))| (k, s / f64::from(n)))
                .collect(),
        }
    }

    pub fn height_m(&self, x: f64, y: f64) -> Option<f64> {
        let k = (
            (x / self.cell_m).floor() as i64,
            (y / self.cell_m).floor() as i64,
        );
        self.cells.get(&k).copied()
    }
}

#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct BreathingConfig {
    pub enabled: bool,
    /// Rise above the mapped surface that means inspiration (m).
    pub epsilon_m: f64,
    /// Extra pressing force during inspiration (N).
    pub force_boost_n: f64,
    pub voxel_m: f64,
    pub cell_m: f64,
    /// Nominal tissue model for the indentation compensation: modulus (Pa), length scale (m), face area (m^2).
    pub nominal_modulus_pa: f64,
    pub nominal_length_scale_m: f64,
    pub nominal_face_area_m2: f64,
    /// Contact time watched before detecting, to find the end-exhale residual (s).
    pub baseline_window_s: f64,
    /// Pressing force that counts as contact for the detector (N).
    pub contact_force_n: f64,
}

impl Validate for BreathingConfig {
    fn check(&self, c: &mut Checker) {
        c.above(
            "epsilon_m",
            self.epsilon_m,
            0.0,
            0.02,
            "rise that means inspiration",
        );
        c.range(
            "force_boost_n",
            self.force_boost_n,
            0.0,
            10.0,
            "extra force in inspiration",
        );
        // The surface map's resolution bounds its memory: cells of 1 mm over a 20 cm patch at least.
        c.range("voxel_m", self.voxel_m, 5e-4, 0.05, "point cloud voxel");
        c.range("cell_m", self.cell_m, 1e-3, 0.1, "surface map cell");
        let e = self.nominal_modulus_pa;
        c.range(
            "nominal_modulus_pa",
            e,
            1e3,
            5e5,
            "tissue modulus of the model",
        );
        let l = self.nominal_length_scale_m;
        c.above("nominal_length_scale_m", l, 0.0, 0.1, "tissue length scale");
        let a = self.nominal_face_area_m2;
        c.above("nominal_face_area_m2", a, 0.0, 0.01, "probe face area");
        let w = self.baseline_window_s;
        c.range("baseline_window_s", w, 0.5, 60.0, "end-exhale baseline");
        c.range(
            "contact_force_n",
            self.contact_force_n,
            0.0,
            20.0,
            "force that counts as contact",
        );
    }
}

impl Default for BreathingConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            epsilon_m: 0.0025,
            force_boost_n: 2.0,
            voxel_m: 0.003,
            cell_m: 0.01,
            nominal_modulus_pa: 20e3,
            nominal_length_scale_m: 0.0106,
            nominal_face_area_m2: 0.0496 * 75f64.to_radians() * 0.013,
            baseline_window_s: 6.0,
            contact_force_n: 1.0,
        }
    }
}

/// The detector: a height map taken once, the end-exhale baseline, then the rule every step.
#[derive(Clone, Debug)]
pub struct BreathingDetector {
    pub config: BreathingConfig,
    map: CellHeightMap,
    watched_s: f64,
    lowest_residual_m: f64,
}

impl BreathingDetector {
    pub fn new(config: BreathingConfig, cloud: &[Point3<f64>]) -> Self {
        let map = CellHeightMap::from_points(cloud, config.voxel_m, config.cell_m);
        Self {
            config,
            map,
            watched_s: 0.0,
            lowest_residual_m: f64::INFINITY,
        }
    }

    /// Indentation the pressing force causes under the nominal tissue model (m).
    pub fn indentation_m(&self, pressing_force_n: f64) -> f64 {
        let c = &self.config;
        if pressing_force_n <= 0.0 {
            return 0.0;
        }
        c.nominal_length_scale_m
            * (pressing_force_n / (c.nominal_face_area_m2 * c.nominal_modulus_pa)).powf(2.0 / 3.0)
    }

    /// Steps the detector: whether the abdomen is expanded now. `None` out of contact, where the map has
    /// no cell under the probe, or while the baseline is still being watched.
    pub fn update(
        &mut self,
        world_from_probe: &Isometry3<f64>,
        pressing_force_n: f64,
        dt_s: f64,
    ) -> Option<bool> {
        if pressing_force_n < self.config.contact_force_n {
            return None;
        }
        let p = world_from_probe.translation.vector;
        let mapped = self.map.height_m(p.x, p.y)?;
        let residual = p.z + self.indentation_m(pressing_force_n) - mapped;
        if self.watched_s < self.config.baseline_window_s {
            self.watched_s += dt_s;
            self.lowest_residual_m = self.lowest_residual_m.min(residual);
            return None;
        }
        Some(residual >= self.lowest_residual_m + self.config.epsilon_m)
    }
}
