//! Body surfaces of a subject. Each region (neck, chest, abdomen) is a height map in a frame aligned with
//! the world that breathing translates along +z; the body is their union (the deepest penetration wins).

use nalgebra::{Point3, Vector3};
use rapier3d::prelude::{Array2, ColliderBuilder, Pose, Rotation, Vector};

use super::breathing::breathing_level;
use super::surface::{HeightMap, SurfaceSample};
use crate::subject::{Breathing, Subject, TissueMechanics};

/// Grid spacing of the surface height maps (m).
pub const SURFACE_SPACING_M: f64 = 0.0025;
/// Length along the body over which the chest section blends into the abdominal one, centred on the
/// xiphoid (m): where the chest and abdomen maps overlap.
pub const TORSO_BLEND_M: f64 = 0.06;
/// Superellipse exponent of the torso cross-section: flatter on top than an ellipse.
pub const TORSO_SUPERELLIPSE_EXPONENT: f64 = 2.5;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Region {
    Neck,
    Chest,
    Abdomen,
}

impl Region {
    pub const ALL: [Region; 3] = [Region::Neck, Region::Chest, Region::Abdomen];

    pub fn as_str(self) -> &'static str {
        match self {
            Region::Neck => "neck",
            Region::Chest => "chest",
            Region::Abdomen => "abdomen",
        }
    }
}

/// One breathing body region.
#[derive(Clone, Debug, PartialEq)]
pub struct BodyRegion {
    pub region: Region,
    /// Heights in the region frame, which at end-exhale coincides with the world.
    pub map: HeightMap,
    /// Tidal rise along +z at end-inhale (m).
    pub rise_m: f64,
    pub tissue: TissueMechanics,
}

/// The surface point under a world point, with the region it belongs to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceHit {
    pub region: Region,
    /// Signed distance to the surface (m), negative inside the body.
    pub signed_distance_m: f64,
    pub surface: SurfaceSample,
    /// Velocity of the surface material (m/s).
    pub surface_velocity_m_per_s: Vector3<f64>,
    pub tissue: TissueMechanics,
}

/// Most regions a body has (neck, chest, abdomen).
pub const MAX_REGIONS: usize = 3;

/// Breathing offset and velocity of each region at one instant (world frame, m and m/s).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RegionOffsets(pub [(Vector3<f64>, Vector3<f64>); MAX_REGIONS]);

/// All body surfaces of one subject.
#[derive(Clone, Debug, PartialEq)]
pub struct PatientBody {
    pub regions: Vec<BodyRegion>,
    pub breathing: Breathing,
}

fn superellipse_height(half_width: f64, height: f64, y: f64) -> f64 {
    let u = (y.abs() / half_width).min(1.0);
    height
        * (1.0 - u.powf(TORSO_SUPERELLIPSE_EXPONENT))
            .max(0.0)
            .powf(1.0 / TORSO_SUPERELLIPSE_EXPONENT)
}

impl PatientBody {
    pub fn from_subject(s: &Subject) -> Self {
        let t = &s.torso;
        let neck_r = s.neck.circumference_m / (2.0 * std::f64::consts::PI);
        let neck_y = 0.93 * neck_r;
        let neck = HeightMap::from_fn(
            [t.clavicle_x_m - 0.01, t.clavicle_x_m + s.neck.length_m],
            [-neck_y, neck_y],
            SURFACE_SPACING_M,
            |_, y| s.neck.axis_height_m + (neck_r * neck_r - y * y).max(0.0).sqrt(),
        );
        // One torso surface for both maps: the abdominal wall rises from the xiphoid toward the navel and
        // falls off below it; the chest section blends into it over the overlap of the two maps, so the
        // maps agree where both exist (at end-exhale) and the probe meets no step at the xiphoid.
        let torso = |x: f64, y: f64| {
            let bulge = 1.0 - 0.08 * ((x - t.navel_x_m) / 0.15).powi(2);
            let abdomen =
                superellipse_height(t.abdomen_half_width_m, t.abdomen_height_m * bulge, y);
            let chest = superellipse_height(t.chest_half_width_m, t.chest_height_m, y);
            let u = ((x - (t.xiphoid_x_m - TORSO_BLEND_M / 2.0)) / TORSO_BLEND_M).clamp(0.0, 1.0);
            let w = u * u * (3.0 - 2.0 * u);
            abdomen * (1.0 - w) + chest * w
        };
        let chest_y = 0.95 * t.chest_half_width_m;
        let chest = HeightMap::from_fn(
            [t.xiphoid_x_m - TORSO_BLEND_M / 2.0, t.clavicle_x_m],
            [-chest_y, chest_y],
            SURFACE_SPACING_M,
            torso,
        );
        let abd_y = 0.95 * t.abdomen_half_width_m;
        let abdomen = HeightMap::from_fn(
            [t.navel_x_m - 0.12, t.xiphoid_x_m + TORSO_BLEND_M / 2.0],
            [-abd_y, abd_y],
            SURFACE_SPACING_M,
            torso,
        );
        let b = &s.breathing;
        PatientBody {
            regions: vec![
                BodyRegion {
                    region: Region::Neck,
                    map: neck,
                    rise_m: b.neck_rise_mm * 1e-3,
                    tissue: s.neck.tissue,
                },
                BodyRegion {
                    region: Region::Chest,
                    map: chest,
                    rise_m: b.chest_rise_mm * 1e-3,
                    tissue: t.chest_tissue,
                },
                BodyRegion {
                    region: Region::Abdomen,
                    map: abdomen,
                    rise_m: b.abdomen_rise_mm * 1e-3,
                    tissue: t.abdomen_tissue,
                },
            ],
            breathing: *b,
        }
    }

    /// World offset of a region at time `t_s` (breathing), and its velocity.
    pub fn region_offset(&self, region: &BodyRegion, t_s: f64) -> (Vector3<f64>, Vector3<f64>) {
        let h = 1e-4;
        let level = breathing_level(&self.breathing, t_s);
        let rate = (breathing_level(&self.breathing, t_s + h)
            - breathing_level(&self.breathing, t_s - h))
            / (2.0 * h);
        (
            Vector3::new(0.0, 0.0, region.rise_m * level),
            Vector3::new(0.0, 0.0, region.rise_m * rate),
        )
    }

    /// Every region's breathing offset and velocity at `t_s`, for many queries at one instant.
    pub fn offsets_at(&self, t_s: f64) -> RegionOffsets {
        let mut out = RegionOffsets::default();
        for (i, r) in self.regions.iter().enumerate().take(MAX_REGIONS) {
            out.0[i] = self.region_offset(r, t_s);
        }
        out
    }

    /// The deepest surface under `p_world` at time `t_s` over all regions, if any region covers it.
    pub fn query(&self, p_world: &Point3<f64>, t_s: f64) -> Option<SurfaceHit> {
        self.query_with(p_world, &self.offsets_at(t_s))
    }

    /// [`PatientBody::query`] with the offsets of [`PatientBody::offsets_at`] computed once.
    pub fn query_with(&self, p_world: &Point3<f64>, offsets: &RegionOffsets) -> Option<SurfaceHit> {
        let mut best: Option<SurfaceHit> = None;
        for (r, &(offset, vel)) in self.regions.iter().zip(offsets.0.iter()) {
            let local = p_world - offset;
            if let Some((d, surface)) = r.map.signed_distance(&local)
                && best.is_none_or(|b| d < b.signed_distance_m)
            {
                best = Some(SurfaceHit {
                    region: r.region,
                    signed_distance_m: d,
                    surface: SurfaceSample {
                        height_m: surface.height_m + offset.z,
                        normal: surface.normal,
                    },
                    surface_velocity_m_per_s: vel,
                    tissue: r.tissue,
                });
            }
        }
        best
    }

    /// Surface height (world z) at world (x, y) and time `t_s`: the highest region there.
    pub fn surface_height_m(&self, x: f64, y: f64, t_s: f64) -> Option<f64> {
        self.regions
            .iter()
            .filter_map(|r| {
                let (offset, _) = self.region_offset(r, t_s);
                r.map.sample(x, y).map(|s| s.height_m + offset.z)
            })
            .reduce(f64::max)
    }
}

/// Rapier collider of a region: a height field in the region frame. Parry's height fields lie in their
/// local x-z plane with heights along y, so the collider is turned +90 degrees about x (local y -> world z,
/// local z -> world -y) and centred on the map.
pub fn region_collider(region: &BodyRegion) -> ColliderBuilder {
    let map = &region.map;
    let ([x0, x1], [y0, y1]) = map.extent_m();
    // Rows advance along local z = world -y, so row 0 is the largest y.
    let (nrows, ncols) = (map.ny, map.nx);
    let mut data = Vec::with_capacity(nrows * ncols);
    for ix in 0..ncols {
        for row in 0..nrows {
            data.push(map.heights_m[ix * map.ny + (map.ny - 1 - row)] as f32);
        }
    }
    let heights = Array2::new(nrows, ncols, data);
    let scale = Vector::new((x1 - x0) as f32, 1.0, (y1 - y0) as f32);
    let centre = Vector::new(((x0 + x1) / 2.0) as f32, ((y0 + y1) / 2.0) as f32, 0.0);
    ColliderBuilder::heightfield(heights, scale).position(Pose::from_parts(
        centre,
        Rotation::from_rotation_x(std::f32::consts::FRAC_PI_2),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::subject::Split;

    #[test]
    fn body_is_under_the_landmarks() {
        let s = Subject::generate(Split::Train, 1);
        let body = PatientBody::from_subject(&s);
        let neck_top = body
            .surface_height_m(s.torso.clavicle_x_m + 0.03, 0.0, 0.0)
            .unwrap();
        let r = s.neck.circumference_m / (2.0 * std::f64::consts::PI);
        assert!(
            (neck_top - (s.neck.axis_height_m + r)).abs() < 5e-4,
            "grid interpolation only"
        );
        let navel = body.surface_height_m(s.torso.navel_x_m, 0.0, 0.0).unwrap();
        assert!((navel - s.torso.abdomen_height_m).abs() < 1e-3);
        assert!(body.surface_height_m(2.0, 0.0, 0.0).is_none());
    }
}
