//! The scripted sonographers behind the decision door: a [`Demonstrator`] is a hand on the probe in
//! assist mode that sees privileged truth ([`Privileged`], a typed input of its own that no [`Policy`]
//! ever gets). It acts every controller step, as a hand does, and makes the demonstrations; the
//! decision plugin ([`crate::decide`]) hands over to it at the first hold step, switches to assist mode
//! (Control then zeroes every stiffness and damping but the force loop) and starts imaging.
//!
//! [`Policy`]: sono_decide::Policy

use nalgebra::Isometry3;
use sono_control::plugin::OperatorCommand;
use sono_control::target::{DriveMode, OperatorInput};
use sono_imaging::anatomy::PatientAnatomy;
use sono_imaging::bmode::{BmodeRenderer, ImagingConfig};
use sono_imaging::plugin::UltrasoundImager;
use sono_imaging::speckle::ScatterField;
use sono_imaging::truth::FrameTruth;

use crate::liver::{LiverConfig, LiverPerception, LiverSonographer, PlaneVisit};
use crate::sonographer::{
    ArteryInView, Perception, ProbeState, ScriptedSonographer, SonographerConfig, SonographerPhase,
};
use crate::task::{Task, liver_goals};

/// What a demonstrator may know that a robot cannot: the simulation's truth, this step.
#[derive(Clone, Copy, Debug)]
pub struct Privileged<'a> {
    /// Simulated time (s).
    pub time_s: f64,
    /// The probe pose as the simulation has it (a hand feels where the probe is).
    pub world_from_probe: Isometry3<f64>,
    /// The ground truth of an ultrasound frame formed since the last step, with its time (s) and width
    /// (px).
    pub new_frame: Option<(f64, &'a FrameTruth, usize)>,
}

impl Privileged<'_> {
    /// The probe as the hand feels it.
    pub fn probe(&self) -> ProbeState {
        ProbeState {
            time_s: self.time_s,
            world_from_probe: self.world_from_probe,
        }
    }
}

/// What a demonstration reports beyond the task's score.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DemoReport {
    /// The demonstrator's reaction delay (s).
    pub reaction_delay_s: f64,
    /// Carotid: how far it scanned up the neck (m).
    pub scanned_m: f64,
    /// Liver: each plane, found or not, and how long its search took.
    pub planes: Vec<PlaneVisit>,
}

/// A scripted demonstrator: a hand on the probe in assist mode, on privileged truth.
pub trait Demonstrator: Send + Sync {
    fn name(&self) -> &str;

    fn task(&self) -> Task;

    /// Whether the hand is on the probe at `time_s`: the door hands over at the first hold step at
    /// which it is (a replay's hand arrives when its recording began).
    fn ready(&self, _time_s: f64) -> bool {
        true
    }

    /// One controller step: the hand's wrench on the probe and the force the loop holds.
    fn act(&mut self, truth: &Privileged<'_>, dt_s: f64) -> OperatorInput;

    /// Set once the demonstration has ended: whether it reached its goal, and why it ended.
    fn finished(&self) -> Option<(bool, String)>;

    /// Events to mark in the recording since the last call (simulated time s, label).
    fn take_marks(&mut self) -> Vec<(f64, String)>;

    fn report(&self) -> DemoReport;
}

impl Demonstrator for ScriptedSonographer {
    fn name(&self) -> &str {
        "scripted-sonographer"
    }

    fn task(&self) -> Task {
        Task::Carotid
    }

    fn act(&mut self, truth: &Privileged<'_>, dt_s: f64) -> OperatorInput {
        if let Some((time_s, t, width)) = truth.new_frame {
            let artery = t.artery_offset(width).map(|a| ArteryInView {
                lateral_offset_m: a.lateral_m,
                depth_m: a.depth_m,
            });
            self.perceive(Perception {
                time_s,
                artery,
                bifurcation_visible: t.bifurcation_visible,
                coupled_fraction: t.coupled_fraction,
            });
        }
        ScriptedSonographer::act(self, &truth.probe(), dt_s)
    }

    fn finished(&self) -> Option<(bool, String)> {
        match self.phase() {
            SonographerPhase::Done { success, reason } => Some((success, reason.to_string())),
            _ => None,
        }
    }

    fn take_marks(&mut self) -> Vec<(f64, String)> {
        ScriptedSonographer::take_marks(self)
    }

    fn report(&self) -> DemoReport {
        DemoReport {
            reaction_delay_s: self.reaction_delay_s(),
            scanned_m: self.scanned_m(),
            planes: Vec::new(),
        }
    }
}

impl Demonstrator for LiverSonographer {
    fn name(&self) -> &str {
        "scripted-sonographer"
    }

    fn task(&self) -> Task {
        Task::Liver
    }

    fn act(&mut self, truth: &Privileged<'_>, dt_s: f64) -> OperatorInput {
        if let Some((time_s, t, _)) = truth.new_frame {
            self.perceive(LiverPerception {
                time_s,
                liver_plane: t.liver_plane,
                coupled_fraction: t.coupled_fraction,
            });
        }
        LiverSonographer::act(self, &truth.probe(), dt_s)
    }

    fn finished(&self) -> Option<(bool, String)> {
        self.done().then(|| {
            let found = self.visits().iter().filter(|v| v.found).count();
            let total = self.visits().len();
            (found == total, format!("{found} of {total} planes found"))
        })
    }

    fn take_marks(&mut self) -> Vec<(f64, String)> {
        LiverSonographer::take_marks(self)
    }

    fn report(&self) -> DemoReport {
        DemoReport {
            reaction_delay_s: self.reaction_delay_s(),
            scanned_m: 0.0,
            planes: self.visits().to_vec(),
        }
    }
}

/// The task's scripted sonographer for `subject`, with episode `seed`.
pub fn scripted_sonographer(
    task: Task,
    subject: &sono_sim::subject::Subject,
    seed: u64,
) -> anyhow::Result<Box<dyn Demonstrator>> {
    Ok(match task {
        Task::Carotid => Box::new(ScriptedSonographer::new(SonographerConfig::default(), seed)),
        Task::Liver => Box::new(LiverSonographer::new(
            liver_goals(subject)?,
            LiverConfig::default(),
            seed,
        )),
    })
}

/// The ultrasound imager of the sim's probe and subject (imaging starts when it is inserted).
pub fn imager_for(world: &sono_sim::world::SimWorld, scatter_seed: u64) -> UltrasoundImager {
    UltrasoundImager::new(
        BmodeRenderer::new(ImagingConfig::for_probe(&world.probe)),
        PatientAnatomy::new(&world.subject),
        ScatterField { seed: scatter_seed },
    )
}

/// Assist mode from now on: Control then gives the force-impedance controller every stiffness and
/// damping zero but the force loop.
pub(crate) fn start_assist(operator: &mut OperatorCommand) {
    operator.mode = DriveMode::Assist;
}
