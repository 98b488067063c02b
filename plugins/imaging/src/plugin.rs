//! The Bevy side of imaging: renders the ultrasound frame at its own rate (default 30 Hz) after the
//! physics step, from the simulation's probe pose and per-element contact, into [`LatestUltrasound`],
//! and the wrist RGB-D camera at the same instant into [`LatestWristCamera`]. Everything that shows or
//! records images (the app's panels, the recorder, policies) reads those two resources. Both images are
//! formed on rayon's pool, in parallel where it has threads to spare.
//!
//! How a frame reaches its readers is the [`FrameDelivery`]: at once (every reader sees each frame in
//! the next step), or pipelined: the frame is formed on rayon's pool while the simulation steps on, and
//! published when its reader asks for it ([`settle_frames`]). A policy looks at frames only when it
//! decides, so its episodes pipeline: the same frames, formed from the same instants, seen at the same
//! decisions, in less wall time.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::Mutex;
use std::sync::mpsc::{Receiver, sync_channel};

use bevy::app::{App, FixedUpdate, Plugin};
use bevy::ecs::prelude::*;
use nalgebra::Isometry3;
use sono_sim::plugin::{Sim, SimCore, SimSystems, require};

use crate::anatomy::PatientAnatomy;
use crate::bmode::{BmodeRenderer, ProbeView, UltrasoundFrame};
use crate::camera::{CameraConfig, CameraScene, RgbdFrame, probe_from_wrist_camera, render_scene};
use crate::speckle::ScatterField;

/// What the imager needs that does not change during an episode. The app inserts it. Shared, so that
/// a frame can be formed on another thread (pipelined delivery).
#[derive(Resource, Debug, Clone)]
pub struct UltrasoundImager {
    pub renderer: Arc<BmodeRenderer>,
    pub anatomy: Arc<PatientAnatomy>,
    pub scatter: ScatterField,
}

impl UltrasoundImager {
    pub fn new(renderer: BmodeRenderer, anatomy: PatientAnatomy, scatter: ScatterField) -> Self {
        Self {
            renderer: Arc::new(renderer),
            anatomy: Arc::new(anatomy),
            scatter,
        }
    }
}

/// The newest frame, with the simulation time it shows.
#[derive(Resource, Debug, Default)]
pub struct LatestUltrasound {
    pub frame: Option<UltrasoundFrame>,
    pub time_s: f64,
    /// The true probe pose the frame was formed at.
    pub world_from_probe: Isometry3<f64>,
    /// The world's step the frame shows.
    pub step: u64,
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

/// How frames reach their readers.
#[derive(Resource, Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FrameDelivery {
    /// Formed in the step they are due and published at once: every reader sees each frame in the
    /// next step (the app, the recorder, a demonstrator that reacts to every frame).
    #[default]
    Immediate,
    /// Formed on rayon's pool while the simulation steps on (at most two frames in the making), and
    /// published, in order, only by [`settle_frames`]: for a reader that asks for frames when it needs
    /// them and handles every published one (the decision door with a policy). Nobody else sees them.
    Pipelined,
}

/// When frames are formed.
#[derive(Resource, Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FrameSchedule {
    /// At the imager's rate, as a probe streams them (every run a person watches, records or scores).
    #[default]
    Stream,
    /// Only the frames a decision maker reads: one in the step before each decision
    /// ([`FrameRequest`]), none between. For a policy's training, where nobody watches, records or
    /// scores the frames in between.
    BeforeDecisions,
}

/// When the next decision reads a frame (the decision door sets it; [`FrameSchedule::BeforeDecisions`]
/// forms the frame in the step that ends at that time).
#[derive(Resource, Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameRequest {
    pub at_s: Option<f64>,
}

/// Whether the wrist camera's frame is formed with each ultrasound frame (on by default; off for a
/// decision maker that never reads it, as the liver plane search).
#[derive(Resource, Debug, Clone, Copy, PartialEq, Eq)]
pub struct WristImaging(pub bool);

impl Default for WristImaging {
    fn default() -> Self {
        Self(true)
    }
}

/// Frames in the making or made and not yet published (pipelined delivery), oldest first.
#[derive(Resource, Default)]
pub struct FramesInFlight {
    jobs: VecDeque<FrameJob>,
}

impl FramesInFlight {
    /// No frame in the making or waiting to be published.
    pub fn is_empty(&self) -> bool {
        self.jobs.is_empty()
    }
}

impl std::fmt::Debug for FramesInFlight {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FramesInFlight")
            .field("frames", &self.jobs.len())
            .finish()
    }
}

type Formed = (UltrasoundFrame, Option<RgbdFrame>);

/// The instant a frame shows.
#[derive(Clone, Copy, Debug)]
struct FrameStamp {
    time_s: f64,
    step: u64,
    /// The true probe pose the frame was formed at.
    world_from_probe: Isometry3<f64>,
}

struct FrameJob {
    stamp: FrameStamp,
    made: Made,
}

enum Made {
    /// On the pool; a panic there comes back as its payload, to be raised here.
    Forming(Mutex<Receiver<std::thread::Result<Formed>>>),
    Done(Box<Formed>),
}

impl FrameJob {
    /// Waits for the frame if it is still forming.
    fn wait(&mut self) {
        self.receive(true);
    }

    /// Whether the frame is formed, without waiting.
    fn poll(&mut self) -> bool {
        self.receive(false)
    }

    /// Takes the frame from the pool if it is there (waiting for it if `wait`); whether it is formed.
    fn receive(&mut self, wait: bool) -> bool {
        let Made::Forming(rx) = &self.made else {
            return true;
        };
        let rx = rx.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        let result = if wait {
            rx.recv().expect("a frame job always sends its result")
        } else {
            match rx.try_recv() {
                Ok(result) => result,
                Err(_) => return false,
            }
        };
        drop(rx);
        self.made = Made::Done(Box::new(
            result.unwrap_or_else(|panic| std::panic::resume_unwind(panic)),
        ));
        true
    }
}

/// Frames in the making at once with pipelined delivery: one while the next forms.
const MAX_FORMING: usize = 2;

/// Which frames in flight [`settle_frames`] publishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Settle {
    /// Those already formed, without waiting.
    Ready,
    /// Every frame formed from a state before `step`, waiting for them (`u64::MAX`: all).
    Before(u64),
}

/// Publishes frames in flight into [`LatestUltrasound`] and [`LatestWristCamera`], oldest first, and
/// calls `each` after each one, so that the reader sees every frame as it would have one step after
/// its instant with immediate delivery. Returns the number published.
pub fn settle_frames(
    in_flight: &mut FramesInFlight,
    latest: &mut LatestUltrasound,
    wrist: &mut LatestWristCamera,
    settle: Settle,
    mut each: impl FnMut(&LatestUltrasound, &LatestWristCamera),
) -> usize {
    let mut published = 0;
    while let Some(job) = in_flight.jobs.front_mut() {
        let ready = match settle {
            Settle::Ready => job.poll(),
            Settle::Before(step) if job.stamp.step < step => {
                job.wait();
                true
            }
            Settle::Before(_) => false,
        };
        if !ready {
            break;
        }
        let job = in_flight.jobs.pop_front().expect("the front job exists");
        let Made::Done(formed) = job.made else {
            unreachable!("a ready job is done")
        };
        publish(latest, wrist, *formed, job.stamp);
        each(latest, wrist);
        published += 1;
    }
    published
}

fn publish(
    latest: &mut LatestUltrasound,
    wrist: &mut LatestWristCamera,
    (ultrasound, wrist_frame): Formed,
    stamp: FrameStamp,
) {
    latest.frame = Some(ultrasound);
    latest.time_s = stamp.time_s;
    latest.step = stamp.step;
    latest.world_from_probe = stamp.world_from_probe;
    latest.frames_rendered += 1;
    wrist.frame = wrist_frame;
    wrist.time_s = stamp.time_s;
    wrist.frame_index = latest.frames_rendered;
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
            .init_resource::<FrameDelivery>()
            .init_resource::<FrameSchedule>()
            .init_resource::<FrameRequest>()
            .init_resource::<WristImaging>()
            .init_resource::<FramesInFlight>()
            .init_resource::<FrameClock>()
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

/// When the newest frame was due (formed or in the making).
#[derive(Resource, Debug, Default)]
struct FrameClock {
    last_s: Option<f64>,
}

/// `Step` (after the physics): a new frame when one is due.
#[allow(
    clippy::too_many_arguments,
    reason = "a Bevy system's parameters are its data access"
)]
fn render_ultrasound(
    sim: Res<Sim>,
    imager: Option<Res<UltrasoundImager>>,
    rate: Res<ImagingRate>,
    fault: Res<ImagingFault>,
    delivery: Res<FrameDelivery>,
    (schedule, request, wrist_imaging): (Res<FrameSchedule>, Res<FrameRequest>, Res<WristImaging>),
    mut clock: ResMut<FrameClock>,
    mut in_flight: ResMut<FramesInFlight>,
    mut latest: ResMut<LatestUltrasound>,
    mut wrist: ResMut<LatestWristCamera>,
    mut health: ResMut<ImagingHealth>,
) {
    let Some(imager) = imager else {
        return;
    };
    let s = sim.0.state();
    let period_s = 1.0 / rate.0;
    let due = match *schedule {
        FrameSchedule::Stream => clock
            .last_s
            .is_none_or(|last_s| s.time_s - last_s >= period_s - 1e-9),
        FrameSchedule::BeforeDecisions => request.at_s.is_some_and(|at_s| {
            s.time_s + 1e-9 >= at_s && clock.last_s.is_none_or(|last_s| last_s + 1e-9 < at_s)
        }),
    };
    if !due {
        return;
    }
    let dropped = fault
        .dropout_s
        .is_some_and(|(from, to)| (from..to).contains(&s.time_s));
    if dropped {
        let late = clock
            .last_s
            .is_some_and(|last_s| s.time_s - last_s > MISSING_AFTER_PERIODS * period_s);
        if late && health.missing_since_s.is_none() {
            health.missing_since_s = clock.last_s.map(|last_s| last_s + period_s);
            health.gaps += 1;
        }
        return;
    }
    health.missing_since_s = None;
    clock.last_s = Some(s.time_s);
    let stamp = FrameStamp {
        time_s: s.time_s,
        step: s.step,
        world_from_probe: s.world_from_probe,
    };
    let form = FrameInputs {
        imager: imager.clone(),
        stamp,
        face: sim.0.face.clone(),
        contact: s.contact.clone(),
        pressing_force_n: s.true_pressing_force_n().max(0.0),
        world_from_camera: s.world_from_probe * probe_from_wrist_camera(),
        scene: wrist_imaging.0.then(|| CameraScene::of(&sim.0)),
    };
    match *delivery {
        FrameDelivery::Immediate => {
            publish(&mut latest, &mut wrist, form.form(), stamp);
        }
        FrameDelivery::Pipelined => {
            // At most two frames in the making: the simulation waits for the imager when it is slower.
            let forming = |job: &&mut FrameJob| matches!(job.made, Made::Forming(_));
            if in_flight.jobs.iter_mut().filter(forming).count() >= MAX_FORMING
                && let Some(oldest) = in_flight.jobs.iter_mut().find(forming)
            {
                oldest.wait();
            }
            let (tx, rx) = sync_channel(1);
            rayon::spawn(move || {
                let formed = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| form.form()));
                // The receiver is gone only when the app is: nobody wants the frame then.
                let _ = tx.send(formed);
            });
            in_flight.jobs.push_back(FrameJob {
                stamp,
                made: Made::Forming(Mutex::new(rx)),
            });
        }
    }
}

/// Everything one instant's two images are formed from, owned.
struct FrameInputs {
    imager: UltrasoundImager,
    stamp: FrameStamp,
    face: Vec<sono_sim::probe::FaceElement>,
    contact: sono_sim::contact::ContactField,
    pressing_force_n: f64,
    world_from_camera: Isometry3<f64>,
    /// The wrist camera's scene (`None`: no wrist frame).
    scene: Option<CameraScene>,
}

impl FrameInputs {
    /// The two images of one instant are independent: formed side by side on rayon's pool (the same
    /// frames on any number of threads).
    fn form(&self) -> Formed {
        let view = ProbeView {
            world_from_probe: &self.stamp.world_from_probe,
            face: &self.face,
            contact: &self.contact,
            time_s: self.stamp.time_s,
            pressing_force_n: self.pressing_force_n,
        };
        let ultrasound = || {
            self.imager
                .renderer
                .render(&self.imager.anatomy, &self.imager.scatter, &view)
        };
        match &self.scene {
            Some(scene) => {
                let (u, w) = rayon::join(ultrasound, || {
                    render_scene(
                        &CameraConfig::wrist(),
                        &self.world_from_camera,
                        scene,
                        self.imager.scatter.seed,
                    )
                });
                (u, Some(w))
            }
            None => (ultrasound(), None),
        }
    }
}
