//! `scan`: one scenario run on `MinimalPlugins`, stepped by hand as fast as the CPU allows, with a
//! per-step trace and a summary.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::status::{Ending, RunMonitor, RunStatus};
use anyhow::{Context, Result, bail};
use bevy::MinimalPlugins;
use bevy::app::{App, FixedUpdate};
use bevy::ecs::message::MessageWriter;
use bevy::ecs::prelude::*;
use bevy::time::TimeUpdateStrategy;
use serde::Serialize;
use sono_control::breathing::BreathingDetector;
use sono_control::calibration::FtCalibration;
use sono_control::force_impedance::ForceImpedanceController;
use sono_control::force_position::ForcePositionController;
use sono_control::joint::JointImpedanceGains;
use sono_control::kinematics::ArmKinematics;
use sono_control::normal::probe_facets;
use sono_control::plugin::{
    ActiveRoutine, ContactSense, ControlPlugin, ControlStatus, ControlSystems, Controllers,
    PayloadCompensation, Safety, SafetyRequest,
};
use sono_control::routine::{ContactRoutine, Phase};
use sono_control::safety::{SafetyEvent, SafetyKind, SafetyState, SafetySupervisor};
use sono_control::target::DriveMode;
use sono_imaging::plugin::ImagingHealth;
use sono_record::plugin::{RecordSystems, Recording};
use sono_record::writer::RecorderStatus;
use sono_sim::ft_sensor::PayloadEstimate;
use sono_sim::plugin::{Sensors, Sim, SimPlugin, SimSystems};
use sono_sim::probe::ProbeSpec;
use sono_sim::robot::config::RobotConfig;
use sono_sim::subject::Subject;
use sono_sim::world::SimWorld;
use sono_teleop::plugin::TeleopSystems;

use crate::decide::{ActiveDecider, DecisionPlugin};
use crate::metrics::{DetectionScore, SmoothnessMeter, Stats};
use crate::scenario::Scenario;

/// Options of a run.
#[derive(Clone, Debug, Default)]
pub struct ScanOptions {
    /// Folder for `summary.json` and `trace.csv`; nothing is written when `None`.
    pub out_dir: Option<PathBuf>,
    /// Show a progress bar on stderr.
    pub progress: bool,
    pub limits: RunLimits,
}

/// The ceilings every run has, so that no input makes one run for ever or fill the disk.
#[derive(Clone, Debug, PartialEq)]
pub struct RunLimits {
    /// Simulated-time ceiling (s); `None`: twice the routine's nominal duration plus 10 s.
    pub max_sim_s: Option<f64>,
    /// Wall-clock ceiling (s).
    pub max_wall_s: f64,
    /// Largest `trace.csv` (bytes): past it the trace stops (the summary says when) and the run goes on.
    pub max_trace_bytes: u64,
}

impl Default for RunLimits {
    fn default() -> Self {
        Self {
            max_sim_s: None,
            max_wall_s: 3600.0,
            max_trace_bytes: 1 << 30,
        }
    }
}

/// How long a run goes on after the supervisor stopped the arm, so the retraction shows in the trace (s).
pub const AFTER_SAFETY_STOP_S: f64 = 1.0;

/// `summary.json`.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// Whether the run did what it was for, why not, the force peak over the whole run and the time
    /// of the first contact.
    #[serde(flatten)]
    pub status: RunStatus,
    pub scenario: String,
    pub subject: String,
    pub split: String,
    pub seed: u64,
    pub probe: String,
    pub sim_time_s: f64,
    pub wall_time_s: f64,
    pub real_time_factor: f64,
    pub steps: u64,
    /// True pressing force during the hold phase (N).
    pub contact_force_n: Stats,
    /// The same as the controller sensed it (compensated F/T reading) (N).
    pub sensed_contact_force_n: Stats,
    pub target_force_n: f64,
    /// RMS of (true pressing force - target) during the hold (N).
    pub hold_force_error_rms_n: f64,
    pub max_penetration_mm: f64,
    pub contact_time_s: Option<f64>,
    pub hold_duration_s: f64,
    /// Payload calibration result: estimated probe mass (kg) against the true mass.
    pub calibrated_payload_kg: Option<f64>,
    pub true_payload_kg: f64,
    pub final_phase: Phase,
    /// FNV-1a hash of every step's state bits: equal for bit-identical runs, and stable across builds
    /// and Rust releases (the determinism test pins it per scenario).
    pub state_hash: String,
    /// Which controller ran the Cartesian phases.
    pub controller: String,
    /// RMS of (true pressing force - the controller's force target, boost included) over sweep and hold (N).
    pub force_error_rms_n: f64,
    /// Mean |dF/dt| of the sensed pressing force over 100 ms means, sweep and hold (N/s): UltraDP's
    /// smoothness metric.
    pub mean_abs_dfdt_n_per_s: f64,
    /// Sweep: RMS and largest lateral deviation from the sweep line (mm), and the length covered (mm).
    pub sweep_path_error_rms_mm: Option<f64>,
    pub sweep_path_error_max_mm: Option<f64>,
    pub sweep_length_mm: Option<f64>,
    pub normal_alignment: bool,
    /// Breathing detection against the truth (the skin under the probe risen at least epsilon above
    /// end-exhale), when enabled.
    pub breathing_detection: Option<BreathingSummary>,
    pub safety_events: Vec<SafetyEvent>,
    /// Simulated time at which `trace.csv` reached its size ceiling and stopped, if it did.
    pub trace_truncated_at_s: Option<f64>,
}

#[derive(Clone, Copy, Debug, Serialize)]
pub struct BreathingSummary {
    pub precision: f64,
    pub recall: f64,
    pub score: DetectionScore,
}

/// The trace writer and the running metrics, filled in `Record`.
#[derive(Resource)]
struct Recorder {
    trace: Option<BufWriter<File>>,
    trace_path: Option<PathBuf>,
    write_error: Option<String>,
    force: Stats,
    sensed_force: Stats,
    sq_error_sum: f64,
    /// Force tracking over sweep and hold.
    tracking_sq_sum: f64,
    tracking_n: u64,
    smoothness: SmoothnessMeter,
    path_sq_sum: f64,
    path_max: f64,
    path_n: u64,
    sweep_progress_m: f64,
    breathing: DetectionScore,
    breathing_epsilon_m: f64,
    max_penetration_m: f64,
    hold_s: f64,
    dt_s: f64,
    target_force_n: f64,
    hasher: fnv::FnvHasher,
    monitor: RunMonitor,
    trace_bytes: u64,
    max_trace_bytes: u64,
    trace_truncated_at_s: Option<f64>,
}

pub const TRACE_HEADER: &str = "time_s,phase,q1_rad,q2_rad,q3_rad,q4_rad,q5_rad,q6_rad,q7_rad,\
probe_x_m,probe_y_m,probe_z_m,probe_qw,probe_qx,probe_qy,probe_qz,\
ft_raw_fx_n,ft_raw_fy_n,ft_raw_fz_n,ft_raw_tx_nm,ft_raw_ty_nm,ft_raw_tz_nm,\
sensed_fx_n,sensed_fy_n,sensed_fz_n,sensed_tx_nm,sensed_ty_nm,sensed_tz_nm,\
true_fx_n,true_fy_n,true_fz_n,true_tx_nm,true_ty_nm,true_tz_nm,\
max_penetration_m,contact_fraction,force_target_n,safety_state";

fn record(
    sim: Res<Sim>,
    routine: Res<ActiveRoutine>,
    sensors: Res<Sensors>,
    sense: Res<ContactSense>,
    status: Res<ControlStatus>,
    safety: Res<Safety>,
    mut rec: ResMut<Recorder>,
) {
    let s = sim.0.state();
    let phase = routine.routine.phase();
    let sensed = sensors.contact_wrench_probe.unwrap_or_default();
    let true_force = s.true_pressing_force_n();
    let sensed_force = -sensed.force_n.z;
    if phase == Phase::Hold {
        rec.force.push(true_force);
        rec.sensed_force.push(sensed_force);
        let e = true_force - rec.target_force_n;
        rec.sq_error_sum += e * e;
        rec.hold_s += rec.dt_s;
    }
    if matches!(phase, Phase::Sweep | Phase::Hold) {
        let e = true_force - status.force_target_n;
        rec.tracking_sq_sum += e * e;
        rec.tracking_n += 1;
        let dt = rec.dt_s;
        rec.smoothness.push(sensed_force, dt);
        if let Some(detected) = sense.inspiration_detected {
            // Truth: the skin under the probe has risen at least epsilon above end-exhale (t = 0).
            let p = s.world_from_probe.translation.vector;
            let body = &sim.0.body;
            let rise = body
                .surface_height_m(p.x, p.y, s.time_s)
                .zip(body.surface_height_m(p.x, p.y, 0.0));
            if let Some((now, exhale)) = rise {
                let truth = now - exhale >= rec.breathing_epsilon_m;
                rec.breathing.push(detected, truth);
            }
        }
    }
    if phase == Phase::Sweep
        && let Some(line) = routine.routine.sweep_line()
    {
        let d = s.world_from_probe.translation.vector - line.start_m;
        let lateral_m = d.dot(&line.lateral).abs();
        rec.path_sq_sum += lateral_m * lateral_m;
        rec.path_max = rec.path_max.max(lateral_m);
        rec.path_n += 1;
        rec.sweep_progress_m = rec.sweep_progress_m.max(d.dot(&line.direction));
    }
    rec.max_penetration_m = rec.max_penetration_m.max(s.contact.max_penetration_m());
    rec.monitor
        .observe(s.time_s, true_force, s.contact.contact_fraction() > 0.0);
    sim.0.state_bits_hash(&mut rec.hasher);
    if rec.write_error.is_some() || rec.trace_truncated_at_s.is_some() {
        return;
    }
    if rec.trace.is_none() {
        return;
    }
    let p = s.world_from_probe.translation.vector;
    let r = s.world_from_probe.rotation.quaternion();
    let mut line = format!("{:.3},{:?}", s.time_s, phase);
    for v in s
        .q_rad
        .iter()
        .chain(p.iter())
        .chain([r.w, r.i, r.j, r.k].iter())
        .chain(s.ft_raw_sensor.as_array().iter())
        .chain(sensed.as_array().iter())
        .chain(s.true_contact_probe.as_array().iter())
        .chain(
            [
                s.contact.max_penetration_m(),
                s.contact.contact_fraction(),
                status.force_target_n,
            ]
            .iter(),
        )
    {
        line.push(',');
        line.push_str(&format!("{v:.9e}"));
    }
    line.push_str(&format!(",{:?}\n", safety.supervisor.state().name()));
    if rec.trace_bytes + line.len() as u64 > rec.max_trace_bytes {
        rec.trace_truncated_at_s = Some(s.time_s);
        return;
    }
    rec.trace_bytes += line.len() as u64;
    let Some(w) = rec.trace.as_mut() else { return };
    if let Err(e) = w.write_all(line.as_bytes()) {
        let path = rec.trace_path.clone().unwrap_or_default();
        rec.write_error = Some(format!("{}: {e}", path.display()));
    }
}

/// `Control`: a recorder that failed (a full disk: the file keeps every closed chunk) or stopped early
/// (its size ceiling) is a fault of the run, reported to the supervisor once per episode.
fn report_recorder_faults(
    recording: Res<Recording>,
    mut safety: MessageWriter<SafetyRequest>,
    mut reported: Local<bool>,
) {
    let message = match recording.status() {
        Some(RecorderStatus::Failed(why)) => format!("recording failed: {why}"),
        Some(RecorderStatus::Stopped(why)) => format!("recording stopped: {why}"),
        Some(RecorderStatus::Recording) | None => {
            *reported = false;
            return;
        }
    };
    if !*reported {
        *reported = true;
        safety.write(SafetyRequest::Report(SafetyKind::RecorderFault, message));
    }
}

/// `Control` (before the supervisor checks): a gap in the ultrasound frames is reported to it once.
fn report_missing_frames(
    health: Res<ImagingHealth>,
    mut safety: MessageWriter<SafetyRequest>,
    mut seen_gaps: Local<u32>,
) {
    if health.gaps > *seen_gaps {
        *seen_gaps = health.gaps;
        let since = health.missing_since_s.unwrap_or(f64::NAN);
        safety.write(SafetyRequest::Report(
            SafetyKind::ObservationMissing,
            format!("no ultrasound frame since {since:.2} s: holding"),
        ));
    }
}

/// The session library's systems in the pipeline.
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ScanSystems {
    /// `Decide`, after the routine and the devices: the session's decision maker (the scripted
    /// sonographer, a replay, the hand-over to the operator).
    Deciders,
    /// `Control`, before the controllers: faults of the recorder and the imaging, reported to the
    /// supervisor.
    Reports,
    /// `Record`: the trace and the run's metrics.
    Trace,
}

/// A scan in progress: the Bevy app with every plugin and resource in place, stepped by hand.
pub struct ScanApp {
    pub app: App,
    scenario: Scenario,
    expected_s: f64,
    true_payload_kg: f64,
    subject_id: String,
    split: String,
    probe_name: String,
}

impl ScanApp {
    /// Builds the world and the app for `scenario`; opens the trace in `out_dir` if given.
    pub fn new(scenario: &Scenario, out_dir: Option<&Path>) -> Result<Self> {
        Self::with_subject(scenario, scenario.subject.resolve()?, out_dir)
    }

    /// As [`ScanApp::new`], with this subject in place of the scenario's.
    pub fn with_subject(
        scenario: &Scenario,
        subject: Subject,
        out_dir: Option<&Path>,
    ) -> Result<Self> {
        Self::with_extras(scenario, subject, out_dir, |_| {})
    }

    /// As [`ScanApp::with_subject`]; `extras` adds plugins, systems and resources before the app is
    /// finished (demonstrators, recorders, replays).
    pub fn with_extras(
        scenario: &Scenario,
        subject: Subject,
        out_dir: Option<&Path>,
        extras: impl FnOnce(&mut App),
    ) -> Result<Self> {
        // Nothing reaches the simulation unchecked, however the scenario was made.
        scenario.validate()?;
        let robot = RobotConfig::load(&sono_sim::assets::robot())?;
        let probe = ProbeSpec::load(&sono_sim::assets::probe(&scenario.probe))?;
        let world = SimWorld::new(&robot, probe, subject, scenario.sim.clone(), scenario.seed)?;
        let skin = scenario.landmark.skin_point(&world.subject, &world.body)?;
        let kin = ArmKinematics::of(&world);
        let q0 = world.state().q_rad;
        let facets = probe_facets(&world.probe, sono_control::normal::ARC_SEGMENTS);
        // The overhead camera's cloud over the scan region at the start (end-exhale) maps the surface.
        let breathing = scenario.breathing.enabled.then(|| {
            use sono_imaging::camera::{CameraConfig, render_rgbd, world_from_overhead_camera};
            use sono_imaging::raster::{robot_solids, without_robot};
            let c = skin.position_m;
            let frame = render_rgbd(
                &CameraConfig::overhead(),
                &world_from_overhead_camera(c.x),
                &world,
                scenario.seed,
            );
            // The arm's own points go (it knows its pose); what it hides stays unmapped.
            let near: Vec<_> =
                without_robot(frame.point_cloud_world(), &robot_solids(&world), 0.02)
                    .into_iter()
                    .filter(|p| (p.x - c.x).abs() < 0.1 && (p.y - c.y).abs() < 0.1)
                    .collect();
            BreathingDetector::new(scenario.breathing.clone(), &near)
        });
        let gains = scenario.force_impedance_gains()?;
        let force_position = scenario.force_position_config()?;
        let dt_s = world.config.dt_s;
        let true_payload_kg = world.probe.mass_kg;
        let probe_inertia = world.probe.inertia();
        let (subject_id, split, probe_name) = (
            world.subject.id.clone(),
            world.subject.split.as_str().to_string(),
            world.probe.name.clone(),
        );
        let (trace, trace_path) = match out_dir {
            Some(dir) => {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("cannot create {}", dir.display()))?;
                let path = dir.join("trace.csv");
                let mut f = BufWriter::new(
                    File::create(&path)
                        .with_context(|| format!("cannot create {}", path.display()))?,
                );
                writeln!(f, "{TRACE_HEADER}")
                    .with_context(|| format!("cannot write {}", path.display()))?;
                (Some(f), Some(path))
            }
            None => (None, None),
        };

        let mut app = App::new();
        app.add_plugins(MinimalPlugins)
            .add_plugins((
                SimPlugin {
                    rate_hz: 1.0 / dt_s,
                },
                ControlPlugin,
                DecisionPlugin,
            ))
            .insert_resource(ActiveDecider::routine())
            .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_millis(
                10,
            )))
            .insert_resource(Controllers {
                kin,
                active: scenario.controller,
                force_impedance: ForceImpedanceController::new(gains.clone(), q0),
                tracking_gains: gains.clone(),
                gains_mode: DriveMode::Autonomous,
                force_position: ForcePositionController::new(force_position, q0),
                joint_gains: JointImpedanceGains::default(),
                dt_s,
                normal_alignment: scenario.normal_alignment,
                facets,
                breathing,
            })
            .insert_resource(Safety {
                supervisor: SafetySupervisor::new(scenario.safety.clone()),
                hold: ForceImpedanceController::new(gains, q0),
                nominal_payload: PayloadEstimate::nominal(&probe_inertia),
                log: Vec::new(),
            })
            .insert_resource(ActiveRoutine::new(ContactRoutine::new(
                scenario.routine.clone(),
                skin,
            )))
            .insert_resource(PayloadCompensation(FtCalibration::new(q0)))
            .insert_resource(Recorder {
                trace,
                trace_path,
                write_error: None,
                force: Stats::default(),
                sensed_force: Stats::default(),
                sq_error_sum: 0.0,
                max_penetration_m: 0.0,
                tracking_sq_sum: 0.0,
                tracking_n: 0,
                smoothness: SmoothnessMeter::default(),
                path_sq_sum: 0.0,
                path_max: 0.0,
                path_n: 0,
                sweep_progress_m: 0.0,
                breathing: DetectionScore::default(),
                breathing_epsilon_m: scenario.breathing.epsilon_m,
                hold_s: 0.0,
                dt_s,
                target_force_n: scenario.routine.target_force_n,
                hasher: fnv::FnvHasher::default(),
                monitor: RunMonitor::default(),
                trace_bytes: 0,
                max_trace_bytes: RunLimits::default().max_trace_bytes,
                trace_truncated_at_s: None,
            })
            .insert_resource(Sim(world))
            .configure_sets(
                FixedUpdate,
                (
                    ScanSystems::Deciders
                        .in_set(SimSystems::Decide)
                        .after(ControlSystems::Routine)
                        .after(TeleopSystems::Drive),
                    ScanSystems::Reports
                        .in_set(SimSystems::Control)
                        .before(ControlSystems::Controllers),
                    ScanSystems::Trace
                        .in_set(SimSystems::Record)
                        .after(RecordSystems::Samples),
                ),
            )
            .add_systems(FixedUpdate, record.in_set(ScanSystems::Trace));
        #[cfg(debug_assertions)]
        sono_sim::plugin::deny_ambiguities(&mut app);
        extras(&mut app);
        if app.world().contains_resource::<Recording>() {
            app.add_systems(
                FixedUpdate,
                report_recorder_faults.in_set(ScanSystems::Reports),
            );
        }
        if app.world().contains_resource::<ImagingHealth>() {
            app.add_systems(
                FixedUpdate,
                report_missing_frames
                    .in_set(ScanSystems::Reports)
                    .after(report_recorder_faults),
            );
        }
        app.finish();
        app.cleanup();
        let r = &scenario.routine;
        let expected_s = sono_control::calibration::PayloadCalibration::duration_s()
            + r.approach_duration_s
            + 0.5
            + r.standoff_m / r.descend_speed_m_per_s
            + r.target_force_n / r.ramp_rate_n_per_s
            + r.sweep
                .as_ref()
                .map_or(0.0, |s| s.length_m / s.speed_m_per_s)
            + r.hold_s;
        Ok(Self {
            app,
            scenario: scenario.clone(),
            expected_s,
            true_payload_kg,
            subject_id,
            split,
            probe_name,
        })
    }

    /// Simulated seconds a nominal run of this scenario takes.
    pub fn expected_duration_s(&self) -> f64 {
        self.expected_s
    }

    pub fn sim(&self) -> &SimWorld {
        &self.app.world().resource::<Sim>().0
    }

    /// The probe's asset name (`assets/probes/NAME.toml`; the spec's `name` is for display).
    pub fn probe_asset(&self) -> &str {
        &self.scenario.probe
    }

    pub fn routine(&self) -> &ContactRoutine {
        &self.app.world().resource::<ActiveRoutine>().routine
    }

    pub fn routine_mut(&mut self) -> Mut<'_, ActiveRoutine> {
        self.app.world_mut().resource_mut::<ActiveRoutine>()
    }

    pub fn safety(&self) -> &Safety {
        self.app.world().resource::<Safety>()
    }

    pub fn safety_mut(&mut self) -> Mut<'_, Safety> {
        self.app.world_mut().resource_mut::<Safety>()
    }

    pub fn controllers_mut(&mut self) -> Mut<'_, Controllers> {
        self.app.world_mut().resource_mut::<Controllers>()
    }

    pub fn status(&self) -> &ControlStatus {
        self.app.world().resource::<ControlStatus>()
    }

    pub fn sim_mut(&mut self) -> Mut<'_, Sim> {
        self.app.world_mut().resource_mut::<Sim>()
    }

    /// The compensated contact wrench the controller sees (probe frame), once calibrated.
    pub fn sensed_contact(&self) -> Option<sono_sim::ft_sensor::Wrench> {
        self.app.world().resource::<Sensors>().contact_wrench_probe
    }

    /// Advances 10 ms (ten 1 kHz steps) and checks for failure.
    pub fn update(&mut self) -> Result<()> {
        if let Some(reason) = self.step()? {
            bail!("scan `{}` failed: {reason}", self.scenario.name);
        }
        Ok(())
    }

    /// Advances 10 ms; a failed routine is `Ok(Some(why))` (with the safety events so far), a diverged
    /// simulation or an unwritable trace an error.
    fn step(&mut self) -> Result<Option<String>> {
        self.app.update();
        let world = self.app.world();
        if let Some(e) = &world.resource::<ActiveRoutine>().error {
            let events: Vec<String> = world
                .resource::<Safety>()
                .log
                .iter()
                .map(|e| format!("{:.2} s {:?}: {}", e.time_s, e.kind, e.message))
                .collect();
            if events.is_empty() {
                return Ok(Some(e.clone()));
            }
            return Ok(Some(format!("{e}; safety events: {}", events.join("; "))));
        }
        if let Some(e) = &world.resource::<Recorder>().write_error {
            bail!("trace could not be written: {e}");
        }
        let state = world.resource::<Sim>().0.state();
        if !state.q_rad.iter().all(|v| v.is_finite()) {
            bail!(
                "scan `{}`: the simulation diverged at t = {:.3} s",
                self.scenario.name,
                state.time_s
            );
        }
        Ok(None)
    }

    /// The simulated-time ceiling of this run under `limits` (s).
    pub fn sim_time_ceiling_s(&self, limits: &RunLimits) -> f64 {
        limits.max_sim_s.unwrap_or(self.expected_s * 2.0 + 10.0)
    }

    /// Caps `trace.csv` at `bytes`.
    pub fn set_trace_ceiling(&mut self, bytes: u64) {
        self.app
            .world_mut()
            .resource_mut::<Recorder>()
            .max_trace_bytes = bytes;
    }

    /// Ends the run as `ending` (the first ending given stays).
    pub fn end(&mut self, ending: Ending) {
        self.app
            .world_mut()
            .resource_mut::<Recorder>()
            .monitor
            .end(ending);
    }

    /// Whether the supervisor has held the arm stopped for `after_s` since the last step it was not.
    fn stopped_for(&self, after_s: f64, since: &mut Option<f64>) -> bool {
        let t = self.sim().state().time_s;
        if matches!(self.safety().supervisor.state(), SafetyState::Stopped(_)) {
            let start = *since.get_or_insert(t);
            t - start >= after_s
        } else {
            *since = None;
            false
        }
    }

    /// Steps until `done` says so, the supervisor has stopped the arm (plus
    /// [`AFTER_SAFETY_STOP_S`]), or a ceiling of `limits` is reached; records how it ended.
    pub fn run_until(
        &mut self,
        limits: &RunLimits,
        mut done: impl FnMut(&mut Self) -> Option<Ending>,
        mut on_step: impl FnMut(&Self),
    ) -> Result<Ending> {
        let sim_limit_s = self.sim_time_ceiling_s(limits);
        let wall = Instant::now();
        let mut stopped_since = None;
        let ending = loop {
            if let Some(reason) = self.step()? {
                break Ending::RoutineFailed { reason };
            }
            on_step(self);
            if let Some(e) = done(self) {
                break e;
            }
            if self.stopped_for(AFTER_SAFETY_STOP_S, &mut stopped_since) {
                break Ending::SafetyStop;
            }
            if !(self.sim().state().time_s <= sim_limit_s) {
                break Ending::SimTimeCeiling {
                    limit_s: sim_limit_s,
                };
            }
            if !(wall.elapsed().as_secs_f64() <= limits.max_wall_s) {
                break Ending::WallClockCeiling {
                    limit_s: limits.max_wall_s,
                };
            }
        };
        self.end(ending.clone());
        Ok(ending)
    }

    /// Runs the routine to its end, a safety stop or a ceiling (the summary's status says which).
    pub fn run_to_end(&mut self, progress: bool, limits: &RunLimits) -> Result<Ending> {
        let bar = progress.then(|| {
            let bar = indicatif::ProgressBar::new((self.expected_s * 1000.0) as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{prefix} [{bar:40}] {msg} ({elapsed} wall)",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            bar.set_prefix(format!("scan {}", self.scenario.name));
            bar
        });
        self.set_trace_ceiling(limits.max_trace_bytes);
        let ending = self.run_until(
            limits,
            |scan| (scan.routine().phase() == Phase::Done).then_some(Ending::Completed),
            |scan| {
                if let Some(bar) = &bar {
                    let (phase, t) = (scan.routine().phase(), scan.sim().state().time_s);
                    bar.set_position((t * 1000.0) as u64);
                    bar.set_message(format!("{phase:?} t={t:.1}s"));
                }
            },
        )?;
        if let Some(bar) = bar {
            bar.finish_and_clear();
        }
        Ok(ending)
    }

    /// The run's status so far (final once the run has ended).
    pub fn run_status(&self) -> RunStatus {
        let mut monitor = self.app.world().resource::<Recorder>().monitor.clone();
        for e in &self.safety().log {
            monitor.safety(e);
        }
        monitor.status()
    }

    /// Flushes the trace and summarises the run.
    pub fn finish(mut self, wall_time_s: f64) -> Result<Summary> {
        let status = self.run_status();
        let routine = self.routine();
        let calibration = &self.app.world().resource::<PayloadCompensation>().0;
        let (contact_time_s, calibrated_payload_kg, final_phase) = (
            routine.contact_time_s,
            calibration.estimate().map(|p| p.mass_kg),
            routine.phase(),
        );
        let (sim_time_s, steps) = (self.sim().state().time_s, self.sim().state().step);
        let safety_events = self.safety().log.clone();
        let controller = self
            .app
            .world()
            .resource::<Controllers>()
            .active
            .as_str()
            .to_string();
        let mut rec = self.app.world_mut().resource_mut::<Recorder>();
        if let Some(mut w) = rec.trace.take() {
            let path = rec.trace_path.clone().unwrap_or_default();
            w.flush()
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
        let n = rec.force.count().max(1) as f64;
        let trace_truncated_at_s = rec.trace_truncated_at_s;
        Ok(Summary {
            status,
            scenario: self.scenario.name.clone(),
            subject: self.subject_id,
            split: self.split,
            seed: self.scenario.seed,
            probe: self.probe_name,
            sim_time_s,
            wall_time_s,
            real_time_factor: sim_time_s / wall_time_s.max(1e-9),
            steps,
            contact_force_n: rec.force,
            sensed_contact_force_n: rec.sensed_force,
            target_force_n: self.scenario.routine.target_force_n,
            hold_force_error_rms_n: (rec.sq_error_sum / n).sqrt(),
            max_penetration_mm: rec.max_penetration_m * 1e3,
            contact_time_s,
            hold_duration_s: rec.hold_s,
            calibrated_payload_kg,
            true_payload_kg: self.true_payload_kg,
            final_phase,
            state_hash: format!("{:016x}", std::hash::Hasher::finish(&rec.hasher)),
            controller,
            force_error_rms_n: (rec.tracking_sq_sum / rec.tracking_n.max(1) as f64).sqrt(),
            mean_abs_dfdt_n_per_s: rec.smoothness.mean_abs_dfdt_n_per_s(),
            sweep_path_error_rms_mm: (rec.path_n > 0)
                .then(|| (rec.path_sq_sum / rec.path_n as f64).sqrt() * 1e3),
            sweep_path_error_max_mm: (rec.path_n > 0).then(|| rec.path_max * 1e3),
            sweep_length_mm: (rec.path_n > 0).then(|| rec.sweep_progress_m * 1e3),
            normal_alignment: self.scenario.normal_alignment,
            breathing_detection: self.scenario.breathing.enabled.then(|| BreathingSummary {
                precision: rec.breathing.precision(),
                recall: rec.breathing.recall(),
                score: rec.breathing,
            }),
            safety_events,
            trace_truncated_at_s,
        })
    }
}

impl std::fmt::Debug for ScanApp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ScanApp")
            .field("scenario", &self.scenario.name)
            .field("subject", &self.subject_id)
            .finish_non_exhaustive()
    }
}

/// Runs a scenario to completion; returns its summary (also written to `out_dir` with the trace).
pub fn run_scan(scenario: &Scenario, options: &ScanOptions) -> Result<Summary> {
    let mut scan = ScanApp::new(scenario, options.out_dir.as_deref())?;
    let started = Instant::now();
    scan.run_to_end(options.progress, &options.limits)?;
    let summary = scan.finish(started.elapsed().as_secs_f64())?;
    if let Some(dir) = &options.out_dir {
        write_summary(&dir.join("summary.json"), &summary)?;
    }
    Ok(summary)
}

fn write_summary(path: &Path, summary: &Summary) -> Result<()> {
    let text = serde_json::to_string_pretty(summary)?;
    std::fs::write(path, text + "\n").with_context(|| format!("cannot write {}", path.display()))
}
