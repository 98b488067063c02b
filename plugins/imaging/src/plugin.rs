//! The Bevy side of imaging: renders the ultrasound frame at its own rate (default 30 Hz) after the
//! physics step, from the simulation's probe pose and per-element contact, into [`LatestUltrasound`],
//! and the wrist RGB-D camera at the same instant into [`LatestWristCamera`]. Everything that shows or
//! records images (the app's panels, the recorder, policies) reads those two resources.

use bevy::app::{App, FixedUpdate, Plugin};
use bevy::ecs::prelude::*;
use sono_sim::plugin::{Sim, SimSystems, step_world};

use crate::anatomy::PatientAnatomy;
use crate::bmode::{BmodeRenderer, ProbeView, UltrasoundFrame};
use crate::camera::{CameraConfig, RgbdFrame, probe_from_wrist_camera, render_rgbd};
use crate::speckle::ScatterField;

/// What the imager needs that does not change during an episode. The app inserts it.
#[derive(Resource, Debug)]
pub struct UltrasoundImager {
    pub renderer: BmodeRenderer,
    pub anatomy: PatientAnatomy,
    pub scatter: ScatterField,
}

/// The newest frame, with the simulation time it shows.
#[derive(Resource, Debug, Default)]
pub struct LatestUltrasound {
    pub frame: Option<UltrasoundFrame>,
    pub time_s: f64,
    pub frames_rendered: u64,
}

/// The wrist camera's frame taken with the newest ultrasound frame (same simulated time).
#[derive(Resource, Debug, Default)]
pub struct LatestWristCamera {
    pub frame: Option<RgbdFrame>,
    pub time_s: f64,
    /// The [`LatestUltrasound::frames_rendered`] count it goes with.
    pub frame_index: u64,
}

/// Renders at `rate_hz` of simulated time.
#[derive(Debug, Clone)]
pub struct ImagingPlugin {
    pub rate_hz: f64,
}

impl Default for ImagingPlugin {
    fn default() -> Self {
        Self { rate_hz: 30.0 }
    }
}

#[derive(Resource, Debug)]
struct ImagingRate(f64);

impl Plugin for ImagingPlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(ImagingRate(self.rate_hz))
            .init_resource::<LatestUltrasound>()
            .init_resource::<LatestWristCamera>()
            .add_systems(
                FixedUpdate,
                render_ultrasound.in_set(SimSystems::Step).after(step_world),
            );
    }
}

/// `Step` (after the physics): a new frame when one is due.
fn render_ultrasound(
    sim: Option<Res<Sim>>,
    imager: Option<Res<UltrasoundImager>>,
    rate: Res<ImagingRate>,
    mut latest: ResMut<LatestUltrasound>,
    mut wrist: ResMut<LatestWristCamera>,
) {
    let (Some(sim), Some(imager)) = (sim, imager) else {
        return;
    };
    let s = sim.0.state();
    let due = latest.frame.is_none() || s.time_s - latest.time_s >= 1.0 / rate.0 - 1e-9;
    if !due {
        return;
    }
    let view = ProbeView {
        world_from_probe: &s.world_from_probe,
        face: &sim.0.face,
        contact: &s.contact,
        time_s: s.time_s,
        pressing_force_n: s.true_pressing_force_n().max(0.0),
    };
    latest.frame = Some(
        imager
            .renderer
            .render(&imager.anatomy, &imager.scatter, &view),
    );
    latest.time_s = s.time_s;
    latest.frames_rendered += 1;
    wrist.frame = Some(render_rgbd(
        &CameraConfig::wrist(),
        &(s.world_from_probe * probe_from_wrist_camera()),
        &sim.0,
        imager.scatter.seed,
    ));
    wrist.time_s = s.time_s;
    wrist.frame_index = latest.frames_rendered;
}
