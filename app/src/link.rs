//! The simulation thread: the headless live session ([`sono_scan::live`]), paced against the wall
//! clock, publishing a [`View`] for the window and taking [`SimCommand`]s from it. The 1 kHz loop never
//! waits for rendering and rendering never waits for it: they share only the latest view.

use std::collections::{BTreeSet, VecDeque};
use std::sync::mpsc::{Receiver, Sender, TryRecvError, channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use bevy::ecs::schedule::SingleThreadedExecutor;
use sono_control::plugin::ControllerKind;
use sono_control::plugin::{ActiveRoutine, ControlStatus, Controllers, OperatorCommand};
use sono_decide::{Explanation, PlannedPath};
use sono_imaging::plugin::{LatestUltrasound, LatestWristCamera};
use sono_imaging::raster::robot_solids;
use sono_policies::encoder::Landmarks;
use sono_record::plugin::{Recording, Sink};
use sono_scan::decide::ActiveDecider;
use sono_scan::live::{LiveOptions, SessionLog, Started, live_app, take_over};
use sono_scan::scan::ScanApp;
use sono_teleop::mapping::{DeviceAction, ForceSteps};
use sono_teleop::plugin::{DeviceActionMessage, KeyboardKeys, Teleop};

use crate::clock::{Pace, Pacer, RateMeter};
use crate::coach::{CoachSample, CoachWorker};
use crate::reconstruction::ReconstructionWorker;
use crate::view::{RgbImage, SessionView, Source, UltrasoundImage, View, WrenchSample};

/// What the window asks of the simulation.
#[derive(Debug)]
pub enum SimCommand {
    Run,
    Pause,
    /// Advance one update (10 ms) while paused.
    Step,
    SetSpeed(f64),
    /// Before contact, run as fast as the CPU allows (calibration and approach).
    FastSetup(bool),
    /// The window's keys held now (Bevy key code names).
    Keys(BTreeSet<String>),
    /// A button: record, stop, discard, mark, mode, e-stop (the same path as a device's buttons).
    Button(DeviceAction),
    /// A new episode: the same or another task, subject, decider.
    Reset(Box<LiveOptions>),
    /// The operator takes the probe from the policy (`true`, assist mode) or hands it back.
    TakeOver(bool),
    /// Draw this many other plans from the policy's last observation (the trainee's spread view).
    SamplePlans(usize),
    /// Coach the operator's attempts at this trainer exercise (none: no coaching).
    Coach(Option<Box<sono_scan::exercise::Exercise>>),
    Quit,
}

/// The window's force buttons step the target like the keyboard mapping's.
pub const WINDOW_FORCE_STEPS: ForceSteps = ForceSteps {
    default_n: 5.0,
    step_n: 0.5,
    min_n: 1.0,
    max_n: 15.0,
};

/// Seconds of wrench history kept for the plots.
pub const HISTORY_S: f64 = 10.0;

/// The running simulation thread.
#[derive(Debug)]
pub struct SimLink {
    pub commands: Sender<SimCommand>,
    pub view: Arc<Mutex<View>>,
    thread: Option<JoinHandle<()>>,
}

impl SimLink {
    /// Starts the thread with a first episode (errors show in the view).
    pub fn start(options: LiveOptions, running: bool) -> Self {
        let (tx, rx) = channel();
        let view = Arc::new(Mutex::new(View::default()));
        let shared = view.clone();
        let thread = std::thread::Builder::new()
            .name("sonodojo-sim".into())
            .spawn(move || {
                let view = shared.clone();
                let run = std::panic::AssertUnwindSafe(move || {
                    SimThread::new(shared, running).run(options, rx);
                });
                if let Err(panic) = std::panic::catch_unwind(run) {
                    let what = panic
                        .downcast_ref::<String>()
                        .cloned()
                        .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                        .unwrap_or_default();
                    set_error(&view, format!("the simulation stopped: {what}"));
                }
            })
            .ok();
        if thread.is_none() {
            set_error(&view, "could not start the simulation thread".into());
        }
        Self {
            commands: tx,
            view,
            thread,
        }
    }

    pub fn send(&self, command: SimCommand) {
        // The thread only ends on Quit or a panic (whose message the view already has).
        let _ = self.commands.send(command);
    }

    /// A copy of the newest view.
    pub fn latest(&self) -> View {
        self.view
            .lock()
            .map(|v| v.clone())
            .unwrap_or_else(|p| p.into_inner().clone())
    }

    /// Stops the thread, closing the episode being recorded (it is saved, not lost).
    pub fn quit(&mut self) {
        self.send(SimCommand::Quit);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for SimLink {
    fn drop(&mut self) {
        self.quit();
    }
}

fn set_error(view: &Arc<Mutex<View>>, message: String) {
    if let Ok(mut v) = view.lock() {
        v.error = Some(message);
        v.running = false;
    }
}

struct SimThread {
    shared: Arc<Mutex<View>>,
    running: bool,
    fast_setup: bool,
    step_once: bool,
    pacer: Pacer,
    rtf: RateMeter,
    history: VecDeque<WrenchSample>,
    ultrasound: (u64, Option<Arc<UltrasoundImage>>),
    wrist: (u64, Option<Arc<RgbImage>>),
    error: Option<String>,
    body: Option<Arc<sono_sim::patient::body::PatientBody>>,
    options: Option<LiveOptions>,
    epoch: Instant,
    last_publish_s: f64,
    /// Views published so far.
    published: u64,
    /// Plans sampled on demand, until the policy plans again.
    sampled_plans: Arc<Vec<PlannedPath>>,
    /// The episode's structure, grown from every frame formed.
    reconstruction: ReconstructionWorker,
    /// The trainer's live verdicts on the operator's attempt.
    coach: CoachWorker,
    /// When the decider took the probe in contact (s), this episode.
    handover_s: Option<f64>,
    /// The recording the coach is following; it stops with it.
    coached_recording: Option<String>,
    coach_feeding: bool,
    safety_fed: usize,
}

impl SimThread {
    fn new(shared: Arc<Mutex<View>>, running: bool) -> Self {
        Self {
            shared,
            running,
            fast_setup: true,
            step_once: false,
            pacer: Pacer::new(1.0),
            rtf: RateMeter::new(1.0),
            history: VecDeque::new(),
            ultrasound: (0, None),
            wrist: (0, None),
            error: None,
            body: None,
            options: None,
            epoch: Instant::now(),
            last_publish_s: f64::NEG_INFINITY,
            published: 0,
            sampled_plans: Arc::default(),
            reconstruction: ReconstructionWorker::new(),
            coach: CoachWorker::new(),
            handover_s: None,
            coached_recording: None,
            coach_feeding: false,
            safety_fed: 0,
        }
    }

    /// A new attempt for the coach, fed from now on.
    fn restart_coach(&mut self, scan: &ScanApp) {
        self.coach.restart();
        self.coach_feeding = true;
        self.safety_fed = scan.safety().log.len();
    }

    /// After an update: the coach follows the operator's attempt from the hand-over, and a recording
    /// from its start to its stop (the attempt that will be judged).
    fn feed_coach(&mut self, scan: &ScanApp, new_frame: bool) {
        if !self.coach.coaching() || self.handover_s.is_none() {
            return;
        }
        let recording = match &scan.app.world().resource::<Recording>().sink {
            Sink::Session(session) => session.current_path().map(|p| p.display().to_string()),
            Sink::Episode(_) => None,
        };
        if recording != self.coached_recording {
            match &recording {
                Some(_) => self.restart_coach(scan),
                None => self.coach_feeding = false,
            }
            self.coached_recording = recording;
        }
        if !self.coach_feeding {
            return;
        }
        let world = scan.app.world();
        let s = scan.sim().state();
        let t = s.time_s;
        if let Some(w) = world
            .resource::<sono_sim::plugin::Sensors>()
            .contact_wrench_probe
        {
            self.coach.push(CoachSample::Force(
                t,
                sono_control::wrench::pressing_force_n(&w),
            ));
        }
        self.coach.push(CoachSample::Position(
            t,
            s.world_from_probe.translation.vector,
        ));
        if new_frame {
            let latest = world.resource::<LatestUltrasound>();
            if let Some(f) = &latest.frame {
                // The liver's classifier reads the pixels; the carotid's verdicts need the truth only.
                let pixels = match self.coach.task() {
                    Some(sono_scan::task::Task::Liver) => Arc::new(f.pixels.clone()),
                    _ => Arc::default(),
                };
                self.coach.push(CoachSample::Frame(Box::new(
                    sono_scan::exercise::trace::TraceFrame {
                        time_s: latest.time_s,
                        width: f.width,
                        height: f.height,
                        pixels,
                        truth: f.truth.clone(),
                    },
                )));
            }
        }
        let log = &scan.safety().log;
        for e in &log[self.safety_fed.min(log.len())..] {
            self.coach.push(CoachSample::Safety(
                e.time_s,
                format!("safety: {:?}: {}", e.kind, e.message),
            ));
        }
        self.safety_fed = log.len();
    }

    /// Whether the episode scans the carotid (the encoder's task: the linear probe on the neck).
    fn carotid(&self) -> bool {
        self.options
            .as_ref()
            .is_some_and(|o| o.task == sono_scan::task::Task::Carotid)
    }

    fn wall_s(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }

    fn build(&mut self, options: LiveOptions) -> Option<ScanApp> {
        self.history.clear();
        self.sampled_plans = Arc::default();
        self.ultrasound = (0, None);
        self.wrist = (0, None);
        self.rtf.clear();
        self.pacer.restart();
        self.error = None;
        self.body = Some(Arc::new(
            sono_sim::patient::body::PatientBody::from_subject(&options.subject),
        ));
        // The coach waits for this episode's hand-over.
        self.handover_s = None;
        self.coached_recording = None;
        self.coach_feeding = false;
        self.coach.restart();
        self.options = Some(options.clone());
        match live_app(&options) {
            Ok(mut scan) => {
                // One thread per episode's physics, as in the headless runner: deterministic.
                scan.app.edit_schedule(bevy::app::FixedUpdate, |s| {
                    s.set_executor(SingleThreadedExecutor::new());
                });
                self.reconstruction
                    .start(options.task, &options.subject, scan.probe_asset());
                Some(scan)
            }
            Err(e) => {
                self.error = Some(format!("{e:#}"));
                None
            }
        }
    }

    fn run(mut self, options: LiveOptions, rx: Receiver<SimCommand>) {
        let mut scan = self.build(options);
        loop {
            // Commands first.
            loop {
                match rx.try_recv() {
                    Ok(SimCommand::Quit) | Err(TryRecvError::Disconnected) => {
                        if let Some(scan) = scan.as_mut() {
                            close_session(scan);
                        }
                        return;
                    }
                    Ok(SimCommand::Reset(o)) => {
                        if let Some(old) = scan.as_mut() {
                            close_session(old);
                        }
                        scan = self.build(*o);
                    }
                    Ok(c) => {
                        if let Some(scan) = scan.as_mut() {
                            self.apply(c, scan);
                        }
                    }
                    Err(TryRecvError::Empty) => break,
                }
            }
            let Some(app) = scan.as_mut() else {
                self.publish(None);
                std::thread::sleep(Duration::from_millis(20));
                continue;
            };
            let advance = if self.error.is_some() {
                false
            } else if self.step_once {
                self.step_once = false;
                true
            } else if !self.running {
                false
            } else if self.fast_setup && !app.app.world().resource::<Started>().0 {
                self.pacer.restart();
                true
            } else {
                match self.pacer.pace(self.wall_s(), app.sim().state().time_s) {
                    Pace::Step => true,
                    Pace::Wait(s) => {
                        std::thread::sleep(Duration::from_secs_f64(s.min(0.005)));
                        false
                    }
                }
            };
            if advance {
                if let Err(e) = app.update() {
                    self.error = Some(format!("{e:#}"));
                }
                self.collect(app);
            } else if !self.running || self.error.is_some() {
                std::thread::sleep(Duration::from_millis(5));
            }
            let wall = self.wall_s();
            self.rtf.push(wall, app.sim().state().time_s);
            if wall - self.last_publish_s >= 1.0 / 120.0 {
                self.last_publish_s = wall;
                self.publish(Some(app));
            }
        }
    }

    fn apply(&mut self, command: SimCommand, scan: &mut ScanApp) {
        match command {
            SimCommand::Run => {
                self.running = true;
                self.pacer.restart();
            }
            SimCommand::Pause => self.running = false,
            SimCommand::Step => self.step_once = true,
            SimCommand::SetSpeed(s) => self.pacer.set_speed(s),
            SimCommand::FastSetup(on) => self.fast_setup = on,
            SimCommand::Keys(keys) => {
                scan.app.world_mut().insert_resource(KeyboardKeys(keys));
            }
            SimCommand::Button(action) => {
                let world = scan.app.world_mut();
                // What a device's button does inside the teleop plugin, the window's does here.
                match action {
                    DeviceAction::ModeToggle | DeviceAction::ForceUp | DeviceAction::ForceDown => {
                        if let Some(mut t) = world.get_resource_mut::<Teleop>() {
                            t.press(action, &WINDOW_FORCE_STEPS);
                        }
                    }
                    DeviceAction::EStop => {
                        world.write_message(sono_control::plugin::SafetyRequest::EStop);
                    }
                    _ => {}
                }
                // Record, discard, mark (and the e-stop's log line) go the device buttons' way.
                world.write_message(DeviceActionMessage {
                    device: "window",
                    action,
                });
            }
            SimCommand::TakeOver(take) => {
                // Refusals (no policy, not in contact yet) go to the session log the panel shows.
                let world = scan.app.world_mut();
                if let Err(why) = take_over(world, take) {
                    world.resource_mut::<SessionLog>().0.push(why);
                }
            }
            SimCommand::SamplePlans(n) => {
                let mut active = scan.app.world_mut().resource_mut::<ActiveDecider>();
                self.sampled_plans = Arc::new(active.sample_plans(n));
            }
            SimCommand::Coach(exercise) => {
                self.coach.set_exercise(exercise.map(|e| *e));
                self.coached_recording = None;
                if self.handover_s.is_some() {
                    self.restart_coach(scan);
                } else {
                    self.coach_feeding = false;
                }
            }
            SimCommand::Reset(_) | SimCommand::Quit => {}
        }
    }

    /// After an update: the wrench sample, any new images, and the coach's samples.
    fn collect(&mut self, scan: &ScanApp) {
        let world = scan.app.world();
        let t = scan.sim().state().time_s;
        if self.handover_s.is_none() && world.resource::<Started>().0 {
            self.handover_s = Some(t);
            self.restart_coach(scan);
        }
        let frames_before = self.ultrasound.0;
        if let Some(w) = world
            .resource::<sono_sim::plugin::Sensors>()
            .contact_wrench_probe
        {
            self.history.push_back(WrenchSample {
                time_s: t,
                wrench: w,
                force_target_n: Some(world.resource::<ControlStatus>().force_target_n),
                inspiration: world
                    .resource::<sono_control::plugin::ContactSense>()
                    .inspiration_detected,
            });
        }
        while self
            .history
            .front()
            .is_some_and(|s| t - s.time_s > HISTORY_S)
        {
            self.history.pop_front();
        }
        let latest = world.resource::<LatestUltrasound>();
        if latest.frames_rendered != self.ultrasound.0
            && let Some(f) = &latest.frame
        {
            // Asked once per new frame (30 Hz), not on every update.
            let policy_explains = world.resource::<ActiveDecider>().explain().is_some();
            let image = Arc::new(UltrasoundImage {
                width: f.width,
                height: f.height,
                pixels: f.pixels.clone(),
                truth: Some(f.truth.clone()),
                // A policy shows its own reading (its explanation); otherwise the encoder looks.
                detection: (self.carotid() && !policy_explains)
                    .then(|| detect(&f.pixels, f.width, f.height)),
                time_s: latest.time_s,
            });
            // Through the pose the frame was formed at.
            self.reconstruction.live_frame(
                image.clone(),
                f.labels.as_slice().into(),
                latest.world_from_probe,
            );
            self.ultrasound = (latest.frames_rendered, Some(image));
        }
        let wrist = world.resource::<LatestWristCamera>();
        if wrist.frame_index != self.wrist.0
            && let Some(f) = &wrist.frame
        {
            self.wrist = (
                wrist.frame_index,
                Some(Arc::new(RgbImage {
                    width: f.width,
                    height: f.height,
                    rgb: f.rgb.clone(),
                })),
            );
        }
        let new_frame = self.ultrasound.0 != frames_before;
        self.feed_coach(scan, new_frame);
    }

    fn publish(&mut self, scan: Option<&ScanApp>) {
        self.published += 1;
        let view = match scan {
            Some(scan) => self.view_of(scan),
            None => View {
                source: Source::Live,
                published: self.published,
                error: self.error.clone(),
                ..View::default()
            },
        };
        match self.shared.lock() {
            Ok(mut v) => *v = view,
            Err(p) => *p.into_inner() = view,
        }
    }

    fn view_of(&self, scan: &ScanApp) -> View {
        let world = scan.app.world();
        let sim = scan.sim();
        let s = sim.state();
        let controllers = world.resource::<Controllers>();
        let status = world.resource::<ControlStatus>();
        let routine = world.resource::<ActiveRoutine>();
        let operator = world.resource::<OperatorCommand>();
        let safety = scan.safety();
        let teleop = world.get_resource::<Teleop>();
        let options = self.options.as_ref();
        let session = match &world.resource::<Recording>().sink {
            Sink::Session(session) => SessionView {
                recording: session.current_path().map(|p| p.display().to_string()),
                saved: session.saved.len(),
                discarded: session.discarded,
                log: world.resource::<SessionLog>().0.clone(),
                last_saved: session.saved.last().cloned(),
            },
            Sink::Episode(_) => SessionView::default(),
        };
        let active = world.resource::<ActiveDecider>();
        let explanation = active.explain();
        // Samples belong to the plan they were drawn from.
        let plan_time = explanation
            .as_ref()
            .and_then(|e| e.plan.as_ref())
            .map(|p| p.planned_at_s);
        let sampled_plans = if self
            .sampled_plans
            .first()
            .zip(plan_time)
            .is_some_and(|(p, t)| (p.planned_at_s - t).abs() < 1e-9)
        {
            self.sampled_plans.clone()
        } else {
            Arc::default()
        };
        let (coach_view, coach_error) = self.coach.latest();
        let width_m = self
            .carotid()
            .then(|| sono_scan::policies::carotid_image_width_m().ok())
            .flatten();
        let plan_track_shares = match (&explanation, width_m) {
            (Some(e), Some(w)) => plan_track(e, w),
            _ => Vec::new(),
        };
        let guidance_shift_share = explanation.as_ref().zip(width_m).and_then(|(e, w)| {
            let executed = e.plan.as_ref()?.executed as f64;
            e.guidance_probe_m.map(|g| -g.x * executed / w)
        });
        View {
            source: Source::Live,
            time_s: s.time_s,
            step: s.step,
            phase: format!("{:?}", routine.routine.phase()),
            task: options
                .map(|o| o.task.as_str().to_string())
                .unwrap_or_default(),
            subject: sim.subject.id.clone(),
            split: sim.subject.split.as_str().into(),
            bmi: Some(sim.subject.bmi),
            decider: options
                .map(|o| o.decider.label().to_string())
                .unwrap_or_default(),
            probe: sim.probe.name.clone(),
            controller: controllers.active.as_str().into(),
            drive_mode: operator.mode,
            gains: gains_of(controllers),
            force_target_n: status.force_target_n,
            world_from_probe: s.world_from_probe,
            solids: robot_solids(sim),
            body: self.body.clone(),
            wrench: world
                .resource::<sono_sim::plugin::Sensors>()
                .contact_wrench_probe,
            history: Arc::new(self.history.iter().copied().collect()),
            in_contact: s.contact.contact_fraction() > 0.0,
            started: world.resource::<Started>().0,
            safety: safety.supervisor.state().name().into(),
            safety_events: safety.log.len(),
            run_failure: scan.run_status().failure,
            ultrasound: self.ultrasound.1.clone(),
            ultrasound_index: self.ultrasound.0,
            wrist: self.wrist.1.clone(),
            wrist_index: self.wrist.0,
            session,
            devices: teleop.map(|t| t.status.clone()).unwrap_or_default(),
            real_time_factor: self.rtf.rate().unwrap_or(0.0),
            running: self.running && self.error.is_none(),
            published: self.published,
            error: self.error.clone(),
            can_take_over: active.is_policy() && active.handed_over(),
            operator_has_probe: active.operator_has_probe(),
            explanation,
            plan_track_shares,
            guidance_shift_share,
            sampled_plans,
            reconstruction: self.reconstruction.latest(),
            started_at_s: self.handover_s,
            coach: coach_view,
            coach_error,
        }
    }
}

/// Where the artery the policy sees would sit in the image after each planned pose (shares of the
/// width): the plan as the trainee sees it on the image. Empty without a detected artery or a plan.
fn plan_track(e: &Explanation, image_width_m: f64) -> Vec<f64> {
    match (e.seen.first().filter(|l| l.detected), &e.plan) {
        (Some(artery), Some(plan)) => plan.lateral_shares(artery.lateral_share, image_width_m),
        _ => Vec::new(),
    }
}

/// The shipped landmark encoder's reading of a frame (the image only, as a policy sees it), or why the
/// encoder is not available.
fn detect(pixels: &[u8], width: usize, height: usize) -> Result<Landmarks, String> {
    let detector = sono_scan::policies::shipped_detector().map_err(|e| format!("{e:#}"))?;
    Ok(detector.detect(pixels, width, height).0)
}

fn close_session(scan: &mut ScanApp) {
    let t_ns = sono_record::prelude::ns_from_s(scan.sim().state().time_s);
    if let Sink::Session(session) = &mut scan.app.world_mut().resource_mut::<Recording>().sink
        && let Err(e) = session.close(t_ns)
    {
        eprintln!("error: closing the recording: {e}");
    }
}

/// The active controller's main gains, for the controller panel.
fn gains_of(c: &Controllers) -> Vec<(String, String)> {
    match c.active {
        ControllerKind::ForceImpedance => {
            let g = &c.force_impedance.gains;
            let k = g.translational_stiffness_n_per_m;
            let r = g.rotational_stiffness_nm_per_rad;
            vec![
                (
                    "translational stiffness".into(),
                    format!("{:.0} {:.0} {:.0} N/m", k[0], k[1], k[2]),
                ),
                (
                    "rotational stiffness".into(),
                    format!("{:.1} {:.1} {:.1} N m/rad", r[0], r[1], r[2]),
                ),
                ("force kp".into(), format!("{:.3}", g.force_kp)),
                ("force ki".into(), format!("{:.3} /s", g.force_ki_per_s)),
                (
                    "force damping".into(),
                    format!("{:.0} N s/m", g.force_damping_ns_per_m),
                ),
            ]
        }
        ControllerKind::ForcePosition => {
            let g = &c.force_position.config;
            vec![
                ("force kp".into(), format!("{:.4}", g.force_kp)),
                ("force ki".into(), format!("{:.4}", g.force_ki)),
                ("force kd".into(), format!("{:.4}", g.force_kd)),
                ("lateral kp".into(), format!("{:.4}", g.lateral_kp)),
                (
                    "position gain".into(),
                    format!("{:.1} /s", g.position_gain_per_s),
                ),
            ]
        }
    }
}
