//! The Bevy side of imaging: renders the ultrasound frame at its own rate (default 30 Hz) after the
//! physics step, from the simulation's probe pose and per-element contact, into [`LatestUltrasound`],
//! and the wrist RGB-D camera at the same instant into [`LatestWristCamera`]. Everything that shows or
//! records images (the app's panels, the recorder, policies) reads those two resources. Both images are
//! formed on rayon's pool, in parallel where it has threads to spare.

use bevy::app::{App, FixedUpdate, Plugin};
use bevy::ecs::prelude::*;
use sono_sim::plugin::{Sim, SimCore, SimSystems, require};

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
    /// A fault to inject: no frames in this window of simulated time `[from_s, to_s)`.
    pub dropout_s: Option<(f64, f64)>,
}

impl Default for ImagingPlugin {
    fn default() -> Self {
        Self {
            rate_hz: 30.0,
            dropout_s: None,
        }
    }
}

/// Frames later than this many periods mean the imager has stopped delivering.
pub const MISSING_AFTER_PERIODS: f64 = 3.0;

/// Whether the frames keep coming, for the supervisor and the status bar.
#[derive(Resource, Debug, Default, Clone, PartialEq)]
pub struct ImagingHealth {
    /// Simulated time since which no frame has come although one was due, if that is the case now.
    pub missing_since_s: Option<f64>,
    /// Gaps seen so far.
    pub gaps: u32,
}

#[derive(Resource, Debug)]
struct ImagingRate(f64);

/// An injected imaging fault, set from [`ImagingPlugin::dropout_s`] and changeable while running.
#[derive(Resource, Debug, Default, Clone, PartialEq)]
pub struct ImagingFault {
    /// No frames in `[from_s, to_s)` of simulated time.
    pub dropout_s: Option<(f64, f64)>,
}

impl Plugin for ImagingPlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(ImagingRate(self.rate_hz))
            .insert_resource(ImagingFault {
                dropout_s: self.dropout_s,
            })
            .init_resource::<ImagingHealth>()
            .init_resource::<LatestUltrasound>()
            .init_resource::<LatestWristCamera>()
            .configure_sets(
                FixedUpdate,
                ImagingSystems::Render
                    .in_set(SimSystems::Step)
                    .after(SimCore::Physics),
            )
            .add_systems(
                FixedUpdate,
                render_ultrasound.in_set(ImagingSystems::Render),
            );
    }

    fn finish(&self, app: &mut App) {
        require::<Sim>(app, "ImagingPlugin");
    }
}

/// This crate's systems, for the other crates to order against.
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ImagingSystems {
    /// `Step`, after the physics: a new ultrasound and wrist-camera frame when one is due (inserting an
    /// [`UltrasoundImager`] starts imaging).
    Render,
}

/// `Step` (after the physics): a new frame when one is due.
fn render_ultrasound(
    sim: Res<Sim>,
    imager: Option<Res<UltrasoundImager>>,
    rate: Res<ImagingRate>,
    fault: Res<ImagingFault>,
    mut latest: ResMut<LatestUltrasound>,
    mut wrist: ResMut<LatestWristCamera>,
    mut health: ResMut<ImagingHealth>,
) {
    let Some(imager) = imager else {
        return;
    };
    let s = sim.0.state();
    let period_s = 1.0 / rate.0;
    let due = latest.frame.is_none() || s.time_s - latest.time_s >= period_s - 1e-9;
    if !due {
        return;
    }
    let dropped = fault
        .dropout_s
        .is_some_and(|(from, to)| (from..to).contains(&s.time_s));
    if dropped {
        let late =
            latest.frame.is_some() && s.time_s - latest.time_s > MISSING_AFTER_PERIODS * period_s;
        if late && health.missing_since_s.is_none() {
            health.missing_since_s = Some(latest.time_s + period_s);
            health.gaps += 1;
        }
        return;
    }
    health.missing_since_s = None;
    let view = ProbeView {
        world_from_probe: &s.world_from_probe,
        face: &sim.0.face,
        contact: &s.contact,
        time_s: s.time_s,
        pressing_force_n: s.true_pressing_force_n().max(0.0),
    };
    // The two images of one instant are independent: formed side by side on rayon's pool (the same
    // frames on any number of threads).
    let (ultrasound, wrist_frame) = rayon::join(
        || {
            imager
                .renderer
                .render(&imager.anatomy, &imager.scatter, &view)
        },
        || {
            render_rgbd(
                &CameraConfig::wrist(),
                &(s.world_from_probe * probe_from_wrist_camera()),
                &sim.0,
                imager.scatter.seed,
            )
        },
    );
    latest.frame = Some(ultrasound);
    latest.time_s = s.time_s;
    latest.frames_rendered += 1;
    wrist.frame = Some(wrist_frame);
    wrist.time_s = s.time_s;
    wrist.frame_index = latest.frames_rendered;
}
