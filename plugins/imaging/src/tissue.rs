//! Tissue classes, their acoustic properties, and the label classes of the ground-truth map.
//!
//! Values from `shared/design/reference-data.md`: attenuation (Diagnostics 13:855, 2023), impedance and
//! Burger-style scatter parameters mu0 / mu1 / sigma (Burger et al. IEEE TMI 2013). Rows marked there as
//! unverified (muscle scatter, thyroid) are documented defaults.

use serde::{Deserialize, Serialize};

/// What a point of the patient is made of.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Tissue {
    Gel,
    Air,
    Skin,
    Fat,
    Muscle,
    VesselWall,
    Blood,
    Thyroid,
    Cartilage,
    Bone,
    Liver,
    Kidney,
    /// Bile in the gallbladder: anechoic, with posterior enhancement.
    Bile,
    /// Abdominal soft tissue the model does not resolve (bowel wall, mesentery, retroperitoneum).
    Viscera,
    /// Dense collagenous tissue: the portal tracts' fibrous (Glisson) sheath, the diaphragm.
    Fibrous,
    /// Echogenic fat with fibrous septa and small vessels: the renal sinus and the perirenal fat.
    RenalFat,
    /// The renal medullary pyramids: hypoechoic against the cortex.
    RenalMedulla,
    /// Fascia around the neck's muscles, the fibrous septa between their fascicles, the arterial
    /// adventitia and the thyroid's capsule: thin echogenic layers of dense connective tissue.
    Fascia,
    /// The media of the arterial wall (smooth muscle): the hypoechoic band of the intima-media double
    /// line, between the intima's ([`Tissue::VesselWall`]) and the adventitia's echoes.
    ArterialMedia,
}

/// Acoustic properties of one tissue.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Acoustics {
    /// Attenuation (dB/cm/MHz).
    pub attenuation_db_per_cm_mhz: f64,
    /// Acoustic impedance (MRayl).
    pub impedance_mrayl: f64,
    /// Scatterer density (share of voxels holding a scatterer), mean amplitude, amplitude spread.
    pub scatter_density: f64,
    pub scatter_mean: f64,
    pub scatter_std: f64,
}

impl Tissue {
    /// Every tissue class.
    pub const ALL: [Tissue; 19] = [
        Tissue::Gel,
        Tissue::Air,
        Tissue::Skin,
        Tissue::Fat,
        Tissue::Muscle,
        Tissue::VesselWall,
        Tissue::Blood,
        Tissue::Thyroid,
        Tissue::Cartilage,
        Tissue::Bone,
        Tissue::Liver,
        Tissue::Kidney,
        Tissue::Bile,
        Tissue::Viscera,
        Tissue::Fibrous,
        Tissue::RenalFat,
        Tissue::RenalMedulla,
        Tissue::Fascia,
        Tissue::ArterialMedia,
    ];

    pub fn acoustics(self) -> Acoustics {
        let a = |att, z, mu0, mu1, sigma| Acoustics {
            attenuation_db_per_cm_mhz: att,
            impedance_mrayl: z,
            scatter_density: mu0,
            scatter_mean: mu1,
            scatter_std: sigma,
        };
        match self {
            Tissue::Gel => a(0.01, 1.38, 0.0, 0.0, 0.0),
            Tissue::Air => a(10.0, 0.0004, 0.0, 0.0, 0.0),
            Tissue::Skin => a(0.6, 1.99, 0.4, 0.6, 0.3),
            Tissue::Fat => a(0.63, 1.38, 0.5, 0.5, 0.0),
            // Unverified in reference-data.md: between fat and skin.
            Tissue::Muscle => a(0.96, 1.68, 0.5, 0.55, 0.2),
            Tissue::VesselWall => a(1.09, 1.99, 0.2, 0.1, 0.2),
            Tissue::Blood => a(0.15, 1.61, 0.001, 0.0, 0.01),
            // Unverified: homogeneous fine parenchyma (dense scatterers of little spread), about 6 dB over
            // muscle: the normal thyroid is hyperechoic to the strap muscles in front of it.
            Tissue::Thyroid => a(0.8, 1.65, 0.9, 0.85, 0.1),
            Tissue::Cartilage => a(1.5, 2.0, 0.3, 0.3, 0.1),
            Tissue::Bone => a(10.0, 7.8, 0.78, 0.56, 0.1),
            Tissue::Liver => a(0.5, 1.65, 0.19, 1.0, 0.24),
            Tissue::Kidney => a(1.0, 1.62, 0.4, 0.6, 0.3),
            // Unverified: anechoic like blood, attenuating less than tissue (posterior enhancement).
            Tissue::Bile => a(0.05, 1.61, 0.0, 0.0, 0.0),
            // Unverified: a mix of fat and parenchyma, coarser than liver.
            Tissue::Viscera => a(0.6, 1.6, 0.35, 0.6, 0.4),
            // Unverified: impedance of the vessel-wall row (collagen); dense strong scatterers, about
            // 12 dB over liver, for the "bright echogenic walls" of portal veins and the diaphragm.
            Tissue::Fibrous => a(1.5, 1.99, 0.8, 2.0, 0.3),
            // Unverified: fat's impedance, scattering about 10 dB over liver (an echogenic sinus).
            Tissue::RenalFat => a(0.8, 1.45, 0.7, 1.6, 0.4),
            // Unverified: kidney's attenuation and impedance, about 10 dB under the cortex.
            Tissue::RenalMedulla => a(1.0, 1.62, 0.15, 0.35, 0.2),
            // Unverified: collagen's impedance (the skin and vessel-wall rows), scattering about 17 dB
            // over muscle: thin echogenic layers.
            Tissue::Fascia => a(1.0, 1.99, 0.9, 3.0, 0.2),
            // Unverified: muscle's impedance, the vessel-wall row's weak scatter (hypoechoic).
            Tissue::ArterialMedia => a(1.09, 1.68, 0.2, 0.1, 0.2),
        }
    }
}

/// Classes of the per-pixel label map.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum Label {
    Background = 0,
    Skin = 1,
    Fat = 2,
    Muscle = 3,
    CommonCarotid = 4,
    InternalCarotid = 5,
    ExternalCarotid = 6,
    JugularVein = 7,
    Thyroid = 8,
    Trachea = 9,
    Bone = 10,
    VesselWall = 11,
    // The abdominal paper's organ classes that the anatomy has (its segmentation has 16 + background).
    Liver = 12,
    PortalVein = 13,
    HepaticVein = 14,
    InferiorVenaCava = 15,
    Aorta = 16,
    Gallbladder = 17,
    Kidney = 18,
    /// Posterior rib shadow: everything a scanline shows below a rib.
    RibShadow = 19,
    /// A rib cut across (the array crosses it) or along (the array lies along it).
    RibTransverse = 20,
    RibLongitudinal = 21,
    Diaphragm = 22,
    Lung = 23,
    /// Soft tissue the model does not name (bowel, mesentery, heart, retroperitoneum).
    SoftTissue = 24,
}

impl Label {
    pub const COUNT: usize = 25;
    /// Every label, in the order of its code.
    pub const ALL: [Label; Label::COUNT] = [
        Label::Background,
        Label::Skin,
        Label::Fat,
        Label::Muscle,
        Label::CommonCarotid,
        Label::InternalCarotid,
        Label::ExternalCarotid,
        Label::JugularVein,
        Label::Thyroid,
        Label::Trachea,
        Label::Bone,
        Label::VesselWall,
        Label::Liver,
        Label::PortalVein,
        Label::HepaticVein,
        Label::InferiorVenaCava,
        Label::Aorta,
        Label::Gallbladder,
        Label::Kidney,
        Label::RibShadow,
        Label::RibTransverse,
        Label::RibLongitudinal,
        Label::Diaphragm,
        Label::Lung,
        Label::SoftTissue,
    ];

    /// The label of a label-map code (unknown codes read as background).
    pub fn from_code(code: u8) -> Label {
        Label::ALL
            .get(code as usize)
            .copied()
            .unwrap_or(Label::Background)
    }

    /// A display colour for the label image (RGB).
    pub fn colour(self) -> [u8; 3] {
        match self {
            Label::Background => [0, 0, 0],
            Label::Skin => [230, 190, 160],
            Label::Fat => [240, 220, 120],
            Label::Muscle => [170, 60, 60],
            Label::CommonCarotid => [220, 20, 20],
            Label::InternalCarotid => [255, 90, 0],
            Label::ExternalCarotid => [255, 0, 150],
            Label::JugularVein => [40, 60, 230],
            Label::Thyroid => [120, 200, 90],
            Label::Trachea => [120, 220, 230],
            Label::Bone => [250, 250, 250],
            Label::VesselWall => [150, 150, 150],
            Label::Liver => [150, 90, 40],
            Label::PortalVein => [0, 200, 255],
            Label::HepaticVein => [80, 0, 200],
            Label::InferiorVenaCava => [0, 0, 140],
            Label::Aorta => [200, 0, 0],
            Label::Gallbladder => [60, 180, 60],
            Label::Kidney => [230, 140, 200],
            Label::RibShadow => [60, 60, 60],
            Label::RibTransverse => [255, 255, 200],
            Label::RibLongitudinal => [220, 220, 160],
            Label::Diaphragm => [255, 120, 120],
            Label::Lung => [180, 220, 255],
            Label::SoftTissue => [110, 80, 80],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_label_decodes_from_its_own_code() {
        for (code, label) in Label::ALL.iter().enumerate() {
            assert_eq!(*label as usize, code);
            assert_eq!(Label::from_code(code as u8), *label);
        }
        assert_eq!(Label::from_code(Label::COUNT as u8), Label::Background);
    }
}
