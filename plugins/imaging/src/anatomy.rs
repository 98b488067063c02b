//! The whole patient for imaging: the neck above the clavicle ([`NeckAnatomy`]), chest and abdomen below
//! it ([`TorsoAnatomy`]), and the liver standard planes defined on them ([`LiverPlanes`]).

use nalgebra::Point3;
use sono_sim::patient::body::PatientBody;
use sono_sim::subject::Subject;

use crate::neck::{NeckAnatomy, NeckCache, NeckFrame};
use crate::planes::LiverPlanes;
use crate::tissue::{Label, Tissue};
use crate::torso::{TorsoAnatomy, TorsoCache, TorsoFrame};

/// The state the anatomy depends on at one instant.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct AnatomyState {
    pub time_s: f64,
    /// Pressing force of the probe (N): the jugular vein flattens with it.
    pub pressing_force_n: f64,
}

/// Per-instant quantities of every part, computed once per frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AnatomyFrame {
    pub neck: NeckFrame,
    pub torso: TorsoFrame,
}

/// Lookups reused between consecutive samples of a scanline.
#[derive(Clone, Copy, Debug, Default)]
pub struct AnatomyCache {
    neck: NeckCache,
    torso: TorsoCache,
}

/// One subject's anatomy.
#[derive(Clone, Debug)]
pub struct PatientAnatomy {
    pub neck: NeckAnatomy,
    pub torso: TorsoAnatomy,
    pub planes: LiverPlanes,
    clavicle_x_m: f64,
    /// A tissue-mimicking phantom instead of the patient (for checks of the image formation, as a
    /// scanner is checked on a phantom).
    phantom: Option<Phantom>,
}

/// A phantom: two tissues either side of a plane (the same tissue twice for a uniform one).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Phantom {
    /// Above the plane (toward `-normal`) and below it.
    pub upper: Tissue,
    pub lower: Tissue,
    /// A point of the plane and its normal (world frame), pointing into `lower`.
    pub point_m: Point3<f64>,
    pub normal: nalgebra::Vector3<f64>,
}

impl PatientAnatomy {
    pub fn new(subject: &Subject) -> Self {
        let torso = TorsoAnatomy::new(subject);
        let planes = LiverPlanes::new(subject, &PatientBody::from_subject(subject), &torso);
        Self {
            neck: NeckAnatomy::new(subject),
            torso,
            planes,
            clavicle_x_m: subject.torso.clavicle_x_m,
            phantom: None,
        }
    }

    /// A phantom placed where `subject` lies (its surfaces still set the contact).
    pub fn phantom(subject: &Subject, phantom: Phantom) -> Self {
        Self {
            phantom: Some(phantom),
            ..Self::new(subject)
        }
    }

    /// A phantom of `tissue` alone.
    pub fn uniform_phantom(subject: &Subject, tissue: Tissue) -> Self {
        let phantom = Phantom {
            upper: tissue,
            lower: tissue,
            point_m: Point3::origin(),
            normal: nalgebra::Vector3::z(),
        };
        Self::phantom(subject, phantom)
    }

    pub fn frame(&self, state: &AnatomyState) -> AnatomyFrame {
        AnatomyFrame {
            neck: self.neck.frame(state),
            torso: self.torso.frame(state.time_s),
        }
    }

    /// Tissue and label at a world point in the undeformed tissue: the neck at and above the clavicle,
    /// the torso below it.
    #[inline]
    pub fn tissue_at(
        &self,
        p_world: &Point3<f64>,
        frame: &AnatomyFrame,
        cache: &mut AnatomyCache,
    ) -> (Tissue, Label) {
        if let Some(p) = &self.phantom {
            let below = (p_world - p.point_m).dot(&p.normal) > 0.0;
            return (if below { p.lower } else { p.upper }, Label::SoftTissue);
        }
        if p_world.x >= self.clavicle_x_m {
            self.neck
                .tissue_at_cached(p_world, &frame.neck, &mut cache.neck)
        } else {
            self.torso
                .tissue_at_cached(p_world, &frame.torso, &mut cache.torso)
        }
    }
}
