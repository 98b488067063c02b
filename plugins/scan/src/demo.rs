//! The scripted sonographers in a running scan: at the first hold step the force-impedance controller
//! switches to assist mode (zero stiffness and damping, force loop along the probe axis), imaging
//! starts, and the sonographer pushes on the probe until it ends the episode.

use bevy::ecs::prelude::*;
use sono_control::plugin::{ActiveRoutine, OperatorCommand};
use sono_control::routine::Phase;
use sono_control::target::DriveMode;
use sono_imaging::anatomy::PatientAnatomy;
use sono_imaging::bmode::{BmodeRenderer, ImagingConfig};
use sono_imaging::plugin::{LatestUltrasound, UltrasoundImager};
use sono_imaging::speckle::ScatterField;
use sono_record::plugin::Marks;
use sono_sim::plugin::Sim;

use crate::liver::{LiverPerception, LiverSonographer};
use crate::metrics::TaskScore;
use crate::sonographer::{
    ArteryInView, Perception, ProbeState, ScriptedSonographer, SonographerPhase,
};
use crate::task::Task;

/// The scripted sonographer of a task.
pub(crate) enum Demonstrator {
    Carotid(Box<ScriptedSonographer>),
    Liver(Box<LiverSonographer>),
}

impl Demonstrator {
    pub(crate) fn task(&self) -> Task {
        match self {
            Demonstrator::Carotid(_) => Task::Carotid,
            Demonstrator::Liver(_) => Task::Liver,
        }
    }

    pub(crate) fn take_marks(&mut self) -> Vec<(f64, String)> {
        match self {
            Demonstrator::Carotid(s) => s.take_marks(),
            Demonstrator::Liver(s) => s.take_marks(),
        }
    }

    pub(crate) fn reaction_delay_s(&self) -> f64 {
        match self {
            Demonstrator::Carotid(s) => s.reaction_delay_s(),
            Demonstrator::Liver(s) => s.reaction_delay_s(),
        }
    }
}

/// The demonstrator in the app: the sonographer, when it started and how it scores.
#[derive(Resource)]
pub(crate) struct Demo {
    pub(crate) sonographer: Demonstrator,
    /// Step at which assist mode began.
    pub(crate) started_step: Option<u64>,
    pub(crate) frames_seen: u64,
    /// The task's score over the frames since the hand-over.
    pub(crate) score: TaskScore,
    pub(crate) seed: u64,
    /// Set when the sonographer ends the episode: (success, reason, sim time s).
    pub(crate) ended: Option<(bool, String, f64)>,
}

impl Demo {
    pub(crate) fn new(sonographer: Demonstrator, seed: u64) -> Self {
        Self {
            score: TaskScore::new(sonographer.task()),
            sonographer,
            started_step: None,
            frames_seen: 0,
            seed,
            ended: None,
        }
    }
}

/// `Decide` (after the routine): at the first hold step switch to assist, then let the sonographer act.
#[allow(
    clippy::too_many_arguments,
    reason = "a Bevy system's parameters are its data access"
)]
pub(crate) fn drive_sonographer(
    mut commands: Commands,
    mut demo: ResMut<Demo>,
    sim: Res<Sim>,
    routine: Res<ActiveRoutine>,
    latest: Option<Res<LatestUltrasound>>,
    mut operator: ResMut<OperatorCommand>,
    mut marks: ResMut<Marks>,
) {
    if demo.ended.is_some() {
        return;
    }
    let s = sim.0.state();
    if demo.started_step.is_none() {
        if routine.routine.phase() != Phase::Hold {
            return;
        }
        demo.started_step = Some(s.step);
        start_assist(&mut operator);
        commands.insert_resource(imager_for(&sim.0, demo.seed));
    }
    if let Some(latest) = latest
        && latest.frames_rendered > demo.frames_seen
        && let Some(frame) = &latest.frame
    {
        demo.frames_seen = latest.frames_rendered;
        let t = &frame.truth;
        let demo = &mut *demo;
        demo.score.push(t, frame.width, latest.time_s);
        match &mut demo.sonographer {
            Demonstrator::Carotid(sonographer) => {
                let offset = t.artery_offset(frame.width);
                let artery = offset.map(|a| ArteryInView {
                    lateral_offset_m: a.lateral_m,
                    depth_m: a.depth_m,
                });
                sonographer.perceive(Perception {
                    time_s: latest.time_s,
                    artery,
                    bifurcation_visible: t.bifurcation_visible,
                    coupled_fraction: t.coupled_fraction,
                });
            }
            Demonstrator::Liver(sonographer) => {
                sonographer.perceive(LiverPerception {
                    time_s: latest.time_s,
                    liver_plane: t.liver_plane,
                    coupled_fraction: t.coupled_fraction,
                });
            }
        }
    }
    let probe = ProbeState {
        time_s: s.time_s,
        world_from_probe: s.world_from_probe,
    };
    let dt_s = sim.0.config.dt_s;
    let (input, ended) = match &mut demo.sonographer {
        Demonstrator::Carotid(sonographer) => {
            let input = sonographer.act(&probe, dt_s);
            let ended = match sonographer.phase() {
                SonographerPhase::Done { success, reason } => Some((success, reason.to_string())),
                _ => None,
            };
            (input, ended)
        }
        Demonstrator::Liver(sonographer) => {
            let input = sonographer.act(&probe, dt_s);
            let ended = sonographer.done().then(|| {
                let found = sonographer.visits().iter().filter(|v| v.found).count();
                let total = sonographer.visits().len();
                (found == total, format!("{found} of {total} planes found"))
            });
            (input, ended)
        }
    };
    operator.input = input;
    marks.0.extend(demo.sonographer.take_marks());
    if let Some((success, reason)) = ended {
        demo.ended = Some((success, reason, s.time_s));
    }
}

/// The ultrasound imager of the sim's probe and subject (imaging starts when it is inserted).
pub fn imager_for(world: &sono_sim::world::SimWorld, scatter_seed: u64) -> UltrasoundImager {
    UltrasoundImager {
        renderer: BmodeRenderer::new(ImagingConfig::for_probe(&world.probe)),
        anatomy: PatientAnatomy::new(&world.subject),
        scatter: ScatterField { seed: scatter_seed },
    }
}

/// Assist mode from now on: Control then gives the force-impedance controller every stiffness and
/// damping zero but the force loop.
pub(crate) fn start_assist(operator: &mut OperatorCommand) {
    operator.mode = DriveMode::Assist;
}
