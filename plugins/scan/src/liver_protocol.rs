//! The learned liver protocol as a decision maker (the abdominal paper's scan, `interpretation.md`):
//! the planes in the paper's order, each searched by its SAC policy from the scan region's start, with
//! the left-lobe sweep after plane 1 and the intercostal search before plane 8. It reads only the
//! ultrasound frames (the liver perception) and the region planned from the overhead camera before
//! the episode; the frame truth is the evaluation's, never its own.
//!
//! Order ([`stages`]): plane 1, the left-lobe sweep, planes 2-6, plane 7, the intercostal search,
//! plane 8.
//! - **A plane**: the probe glides to the plane's start ([`ScanRegion::start_pose`]), then at most
//!   [`ProtocolConfig::moves_per_plane`] policy moves, back to the start after every
//!   [`ProtocolConfig::reset_every`]. The plane is found on the first frame whose class probability
//!   passes [`ProtocolConfig::confidence`]; otherwise the best-rated frame (the highest probability of
//!   that plane) is kept. The first path takes the policy's mean action; after a reset the actions are
//!   sampled from it (seeded by the episode), since the mean would retrace the same path.
//! - **The left-lobe sweep**: seven poses from plane 1's last, each turned 6 deg further about the
//!   probe's array axis (the paper's "Rx decreased by 6 deg"; for the sagittal plane 1 that fans the
//!   beam toward the patient's left, over the left lobe); a frame at each.
//! - **The intercostal search**: from plane 7's start, 25 candidate poses ([`intercostal_candidates`]:
//!   5 vertical and 5 lateral shifts, 5 turns about the beam and 10 about the probe's y axis); the
//!   first the intercostal classifier accepts, else the one with the largest segmented liver area, is
//!   fanned to +-30 deg about the array; then the same fan 3 cm toward the feet (the second space).
//!
//! [`ProtocolLog`] (shared) tells an evaluation or the app what happened: each plane's result and
//! kept frame, the sweep's and the fans' frames, the intercostal candidates' readings.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use sono_decide::{
    Action, BodyPlan, ClassReading, Decision, EpisodeContext, Explanation, LabelMap, Observation,
    PartState, PlannedPath, Policy, Progress, ScanPart, Thumbnail, UltrasoundImage,
};
use sono_policies::liver::{LiverPerception, LiverReading, PLANE_CLASSES, SEG_NAMES};
use sono_policies::sac::Sac;

use crate::plane_search::{glide_decision, increment, state, within_reach};
use crate::region::{INTERCOSTAL, ScanRegion};

/// The protocol's numbers (the paper's, where it gives them).
#[derive(Clone, Debug, PartialEq)]
pub struct ProtocolConfig {
    /// Policy moves per plane (the paper's 20) and the reset to the start after every `reset_every`
    /// (10).
    pub moves_per_plane: usize,
    pub reset_every: usize,
    /// Classifier probability that counts a plane as found (the paper's 0.8).
    pub confidence: f64,
    /// The left-lobe sweep: poses and the turn between them (deg).
    pub sweep_poses: usize,
    pub sweep_step_deg: f64,
    /// The intercostal fan: its reach either way and its step (deg).
    pub fan_deg: f64,
    pub fan_step_deg: f64,
    /// The second intercostal space, toward the feet (m).
    pub second_space_m: f64,
    /// Intercostal classifier probability that accepts a candidate.
    pub intercostal_threshold: f64,
}

impl Default for ProtocolConfig {
    fn default() -> Self {
        Self {
            moves_per_plane: 20,
            reset_every: 10,
            confidence: 0.8,
            sweep_poses: 7,
            sweep_step_deg: 6.0,
            fan_deg: 30.0,
            fan_step_deg: 10.0,
            second_space_m: 0.03,
            intercostal_threshold: 0.5,
        }
    }
}

/// One part of the protocol.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Stage {
    Plane(u8),
    LeftLobeSweep,
    IntercostalSearch,
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Stage::Plane(p) => write!(f, "plane {p}"),
            Stage::LeftLobeSweep => f.write_str("left-lobe sweep"),
            Stage::IntercostalSearch => f.write_str("intercostal search"),
        }
    }
}

/// The protocol's parts in the paper's order.
pub fn stages() -> Vec<Stage> {
    let mut s = vec![Stage::Plane(1), Stage::LeftLobeSweep];
    s.extend((2..=7).map(Stage::Plane));
    s.extend([Stage::IntercostalSearch, Stage::Plane(8)]);
    s
}

/// The intercostal search's 25 candidates, as offsets of plane 7's start (world shifts, then turns in
/// the probe's frame). The paper gives their counts (5 vertical and 5 lateral translations, 5 Rz and
/// 10 Ry rotations), not their sizes; ours: shifts of 6 and 12 mm either way (half a rib pitch and
/// less) along the body axis and across it, turns of 10-30 deg about the beam and 5-25 deg about the
/// probe's y axis.
pub fn intercostal_candidates() -> Vec<Isometry3<f64>> {
    let shift = |x: f64, y: f64| (Vector3::new(x, y, 0.0), UnitQuaternion::identity());
    let turn = |axis: Vector3<f64>, deg: f64| {
        (
            Vector3::zeros(),
            UnitQuaternion::from_scaled_axis(axis * deg.to_radians()),
        )
    };
    let mut c = Vec::with_capacity(25);
    c.extend([0.0, 0.006, -0.006, 0.012, -0.012].map(|x| shift(x, 0.0)));
    c.extend([0.006, -0.006, 0.012, -0.012, 0.018].map(|y| shift(0.0, y)));
    c.extend([10.0, -10.0, 20.0, -20.0, 30.0].map(|d| turn(Vector3::z(), d)));
    c.extend(
        [
            5.0, -5.0, 10.0, -10.0, 15.0, -15.0, 20.0, -20.0, 25.0, -25.0,
        ]
        .map(|d| turn(Vector3::y(), d)),
    );
    // World shifts are kept as the translation; turns as the rotation (applied in the probe frame).
    c.into_iter()
        .map(|(t, r)| Isometry3::from_parts(Translation3::from(t), r))
        .collect()
}

/// The pose of candidate `offset` (from [`intercostal_candidates`]) around `base`: shifted in the
/// world, turned in the probe's frame.
pub fn candidate_pose(base: &Isometry3<f64>, offset: &Isometry3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(base.translation.vector + offset.translation.vector),
        base.rotation * offset.rotation,
    )
}

/// A transit's (between parts, and back to a start) largest shift and turn per decision period: 2 mm
/// and 1.5 deg, gentler than a policy's move (3 mm, 2.5 deg). Transits of 10 cm and 60 deg in the
/// search's steps passed the supervisor's 0.1 m/s limit in contact.
pub const TRANSIT_SHIFT_M: f64 = 0.002;
pub const TRANSIT_TURN_DEG: f64 = 1.5;

/// Decision periods of a transit over `whole` (to from the target).
pub fn transit_periods(whole: &Isometry3<f64>) -> usize {
    let by_shift = whole.translation.vector.norm() / TRANSIT_SHIFT_M;
    let by_turn = whole.rotation.angle().to_degrees() / TRANSIT_TURN_DEG;
    (by_shift.max(by_turn).ceil() as usize).max(1)
}

/// How one plane went.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PlaneResult {
    pub plane: u8,
    /// The classifier passed the confidence.
    pub found: bool,
    pub moves: usize,
    /// The frame kept (its index): the first above the confidence, else the best-rated.
    pub frame: Option<u64>,
    pub probability: f64,
    /// Where the probe was for the kept frame (world, m).
    pub position_m: [f64; 3],
    /// Simulated times the plane's search began and ended (s).
    pub started_s: f64,
    pub ended_s: f64,
}

/// A frame the intercostal classifier read.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct IntercostalReading {
    pub frame: u64,
    pub probability: f64,
    /// The segmented liver area (share of the frame).
    pub liver_share: f64,
}

/// What the protocol did so far.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ProtocolLog {
    /// The part running now.
    pub stage: Option<Stage>,
    /// Policy moves in the current plane.
    pub moves: usize,
    /// When each part began (simulated s).
    pub stage_starts: Vec<(Stage, f64)>,
    pub planes: Vec<PlaneResult>,
    pub sweep_frames: Vec<u64>,
    pub intercostal_candidates: Vec<IntercostalReading>,
    /// The candidate the classifier accepted (its index), or `None`: the largest liver area's.
    pub intercostal_accepted: Option<usize>,
    pub fan_frames: Vec<u64>,
    /// The newest frame's class probabilities.
    pub probabilities: [f64; PLANE_CLASSES],
    pub finished_s: Option<f64>,
}

/// The eight plane policies (index plane - 1).
pub struct PlanePolicies(pub Vec<Sac>);

impl PlanePolicies {
    /// The shipped ones (`policies/weights/sac_planeN.bpk`); errors name the file.
    pub fn shipped() -> anyhow::Result<Self> {
        Ok(Self(
            (1..=8)
                .map(sono_policies::sac::shipped_policy)
                .collect::<Result<_, _>>()?,
        ))
    }
}

impl std::fmt::Debug for PlanePolicies {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "PlanePolicies({})", self.0.len())
    }
}

/// The plane classifier's and the intercostal head's readings, named.
fn classes(r: &LiverReading) -> Vec<ClassReading> {
    let mut out: Vec<ClassReading> = r
        .plane_probabilities
        .iter()
        .enumerate()
        .map(|(k, &probability)| ClassReading {
            name: if k == 0 {
                "no standard plane".into()
            } else {
                format!("plane {k}")
            },
            probability,
        })
        .collect();
    out.push(ClassReading {
        name: "intercostal space".into(),
        probability: r.intercostal_probability,
    });
    out
}

/// The region as planned: its outline on the skin, the landmarks it was planned from and where each
/// search begins.
pub fn body_plan(region: &ScanRegion) -> BodyPlan {
    let mut points = vec![
        ("xiphoid".to_string(), region.landmarks.xiphoid_m),
        ("navel".to_string(), region.landmarks.navel_m),
    ];
    points.extend(
        region
            .search_starts
            .iter()
            .map(|s| (format!("{}", s.plane), s.skin.position_m)),
    );
    points.extend(
        region
            .start(INTERCOSTAL)
            .map(|s| ("intercostal".to_string(), s.skin.position_m)),
    );
    BodyPlan {
        outline_world_m: region.outline_m.clone(),
        points_world_m: points,
    }
}

/// What a step of the running part asks for.
enum Step {
    Move(Decision),
    Done,
}

/// One plane's search under way.
struct PlaneRun {
    plane: u8,
    start: Isometry3<f64>,
    arrived: bool,
    moves: usize,
    reset_at: Option<usize>,
    /// Best so far: probability, frame, position.
    best: Option<(f64, u64, [f64; 3])>,
    started_s: f64,
}

/// The sweep or a fan: poses visited in turn, a frame kept at each.
struct Poses {
    poses: VecDeque<Isometry3<f64>>,
    /// A frame is due at the pose just reached.
    due: bool,
}

enum Intercostal {
    Candidates {
        base: Isometry3<f64>,
        next: usize,
    },
    Fan {
        centre: Isometry3<f64>,
        poses: Poses,
        space: usize,
    },
}

enum Active {
    Plane(PlaneRun),
    Sweep(Poses),
    Intercostal(Intercostal),
}

/// The protocol as a [`Policy`].
pub struct LiverProtocol {
    region: ScanRegion,
    perception: Arc<LiverPerception>,
    policies: PlanePolicies,
    config: ProtocolConfig,
    log: Arc<Mutex<ProtocolLog>>,
    pending: VecDeque<Stage>,
    active: Option<Active>,
    target: Isometry3<f64>,
    /// Plane 1's last pose: where the sweep begins.
    plane1_end: Option<Isometry3<f64>>,
    pressing_force_n: f64,
    rng: ChaCha8Rng,
    last_frame: Option<u64>,
    done: bool,
    /// What the trainee is shown: the newest frame (shared, not copied) and its reading, a thumbnail
    /// of each plane's kept frame (the best so far while it runs; made only when it changes), the
    /// last move, the moves made.
    last_reading: Option<LiverReading>,
    newest_frame: Option<Arc<UltrasoundImage>>,
    kept: [Option<Arc<Thumbnail>>; 8],
    last_move: Option<PlannedPath>,
    total_moves: usize,
    now_s: f64,
    /// An operator moved the probe: the target is taken from the next observation.
    resync: bool,
    /// Where the frames read are compounded, if anywhere.
    reconstruction: Option<crate::reconstruct::LiveReconstruction>,
}

/// Largest side of a kept frame's thumbnail (px).
pub const THUMBNAIL_PX: usize = 96;

/// A thumbnail of a `width x height` grey frame, its larger side [`THUMBNAIL_PX`].
pub fn thumbnail(frame: u64, pixels: &[u8], width: usize, height: usize) -> Thumbnail {
    let scale = THUMBNAIL_PX as f64 / width.max(height).max(1) as f64;
    let side = |n: usize| ((n as f64 * scale).round() as usize).clamp(1, n.max(1));
    let (w, h) = (side(width), side(height));
    Thumbnail {
        frame,
        width: w,
        height: h,
        pixels: sono_policies::encoder::downsample_to(pixels, (width, height), (w, h)),
    }
}

impl std::fmt::Debug for LiverProtocol {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiverProtocol")
            .field("pending", &self.pending)
            .field("done", &self.done)
            .finish_non_exhaustive()
    }
}

impl LiverProtocol {
    pub fn new(
        region: ScanRegion,
        perception: Arc<LiverPerception>,
        policies: PlanePolicies,
        config: ProtocolConfig,
        log: Arc<Mutex<ProtocolLog>>,
    ) -> Self {
        Self {
            region,
            perception,
            policies,
            config,
            log,
            pending: stages().into(),
            active: None,
            target: Isometry3::identity(),
            plane1_end: None,
            pressing_force_n: 0.0,
            rng: ChaCha8Rng::seed_from_u64(0),
            last_frame: None,
            done: false,
            last_reading: None,
            newest_frame: None,
            kept: Default::default(),
            last_move: None,
            total_moves: 0,
            now_s: 0.0,
            resync: false,
            reconstruction: None,
        }
    }

    /// Compounds every frame it reads into `reconstruction`, labelled by its own segmentation.
    pub fn compound_into(&mut self, reconstruction: crate::reconstruct::LiveReconstruction) {
        self.reconstruction = Some(reconstruction);
    }

    fn log(&self) -> std::sync::MutexGuard<'_, ProtocolLog> {
        self.log
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// One line on the part under way.
    fn activity(&self, log: &ProtocolLog) -> String {
        match &self.active {
            None => "waiting for the first frame in contact".into(),
            Some(Active::Plane(run)) if run.moves == 0 => {
                format!("plane {}: to its start", run.plane)
            }
            Some(Active::Plane(run)) => format!(
                "plane {}: policy move {} of {}, best p {:.2}",
                run.plane,
                run.moves,
                self.config.moves_per_plane,
                run.best.map_or(0.0, |b| b.0)
            ),
            Some(Active::Sweep(_)) => format!(
                "left-lobe sweep: frame {} of {}",
                log.sweep_frames.len(),
                self.config.sweep_poses
            ),
            Some(Active::Intercostal(Intercostal::Candidates { next, .. })) => format!(
                "intercostal search: candidate {next} of {}",
                intercostal_candidates().len()
            ),
            Some(Active::Intercostal(Intercostal::Fan { space, .. })) => format!(
                "intercostal fan, space {}: {} frames",
                space + 1,
                log.fan_frames.len()
            ),
        }
    }

    /// How `stage` stands, for the trainee's progress list.
    fn part(&self, stage: Stage, log: &ProtocolLog) -> ScanPart {
        let running = log.stage == Some(stage) && !self.done;
        let begun = log.stage_starts.iter().any(|(s, _)| *s == stage);
        let (state, probability, thumbnail) = match stage {
            Stage::Plane(p) => {
                let kept = self.kept[usize::from(p - 1)].clone();
                match log.planes.iter().find(|r| r.plane == p) {
                    Some(r) if r.frame.is_none() => (PartState::Missed, None, None),
                    Some(r) => (
                        if r.found {
                            PartState::Found
                        } else {
                            PartState::Kept
                        },
                        Some(r.probability),
                        kept,
                    ),
                    None if running => {
                        let best = match &self.active {
                            Some(Active::Plane(run)) => run.best.map(|b| b.0),
                            _ => None,
                        };
                        (PartState::Running, best, kept)
                    }
                    None => (PartState::Pending, None, None),
                }
            }
            Stage::LeftLobeSweep | Stage::IntercostalSearch => (
                if running {
                    PartState::Running
                } else if begun {
                    PartState::Done
                } else {
                    PartState::Pending
                },
                None,
                None,
            ),
        };
        ScanPart {
            name: stage.to_string(),
            goal: matches!(stage, Stage::Plane(_)),
            state,
            probability,
            thumbnail,
        }
    }

    /// A glide from the target to `to` over `periods` decision periods.
    fn glide_over(&mut self, to: Isometry3<f64>, periods: usize) -> Decision {
        let d = glide_decision(&self.target, &to, periods, self.pressing_force_n);
        self.last_move = Some(PlannedPath {
            planned_at_s: self.now_s,
            world_from_probe: vec![self.target, to],
            executed: 1,
        });
        self.target = to;
        d
    }

    /// A transit from the target to `to` at [`TRANSIT_SHIFT_M`] and [`TRANSIT_TURN_DEG`] a period.
    fn glide_to(&mut self, to: Isometry3<f64>) -> Decision {
        let periods = transit_periods(&(self.target.inverse() * to));
        self.glide_over(to, periods)
    }

    fn begin(&mut self, stage: Stage, time_s: f64) -> Option<Active> {
        {
            let mut log = self.log();
            log.stage = Some(stage);
            log.moves = 0;
            log.stage_starts.push((stage, time_s));
        }
        match stage {
            Stage::Plane(plane) => {
                let Some(start) = self.region.start_pose(plane) else {
                    // No start for this plane (a hole in the cloud): it is missed.
                    self.log().planes.push(PlaneResult {
                        plane,
                        found: false,
                        moves: 0,
                        frame: None,
                        probability: 0.0,
                        position_m: [f64::NAN; 3],
                        started_s: time_s,
                        ended_s: time_s,
                    });
                    return None;
                };
                Some(Active::Plane(PlaneRun {
                    plane,
                    start,
                    arrived: false,
                    moves: 0,
                    reset_at: None,
                    best: None,
                    started_s: time_s,
                }))
            }
            Stage::LeftLobeSweep => {
                let base = self.plane1_end.unwrap_or(self.target);
                let step = -self.config.sweep_step_deg.to_radians();
                let poses = (1..=self.config.sweep_poses)
                    .map(|k| {
                        base * UnitQuaternion::from_scaled_axis(Vector3::x() * step * k as f64)
                    })
                    .collect();
                Some(Active::Sweep(Poses { poses, due: false }))
            }
            Stage::IntercostalSearch => {
                let base = self.region.start_pose(7)?;
                Some(Active::Intercostal(Intercostal::Candidates {
                    base,
                    next: 0,
                }))
            }
        }
    }

    /// The fan about the array axis at `centre`.
    fn fan(&self, centre: &Isometry3<f64>) -> Poses {
        let (reach, step) = (self.config.fan_deg, self.config.fan_step_deg.max(1e-3));
        let n = (2.0 * reach / step).round() as usize;
        let poses = (0..=n)
            .map(|k| {
                let deg = -reach + k as f64 * step;
                centre * UnitQuaternion::from_scaled_axis(Vector3::x() * deg.to_radians())
            })
            .collect();
        Poses { poses, due: false }
    }

    fn step_plane(
        &mut self,
        run: &mut PlaneRun,
        reading: &LiverReading,
        frame: u64,
        time_s: f64,
    ) -> Step {
        if !run.arrived {
            run.arrived = true;
            return Step::Move(self.glide_to(run.start));
        }
        let p = reading.plane_probabilities[usize::from(run.plane)];
        let here = self.target.translation.vector;
        if run.best.is_none_or(|(b, _, _)| p > b) {
            run.best = Some((p, frame, [here.x, here.y, here.z]));
            self.kept[usize::from(run.plane - 1)] = self
                .newest_frame
                .as_ref()
                .map(|f| Arc::new(thumbnail(f.index, &f.pixels, f.width, f.height)));
        }
        let found = p > self.config.confidence;
        if found || run.moves >= self.config.moves_per_plane {
            let (probability, kept, position_m) = run.best.expect("a frame was read");
            self.log().planes.push(PlaneResult {
                plane: run.plane,
                found,
                moves: run.moves,
                frame: Some(kept),
                probability,
                position_m,
                started_s: run.started_s,
                ended_s: time_s,
            });
            if run.plane == 1 {
                self.plane1_end = Some(self.target);
            }
            return Step::Done;
        }
        if run.moves > 0
            && run.moves.is_multiple_of(self.config.reset_every)
            && run.reset_at != Some(run.moves)
        {
            run.reset_at = Some(run.moves);
            return Step::Move(self.glide_to(run.start));
        }
        let policy = &self.policies.0[usize::from(run.plane - 1)];
        let s = state(reading, &(run.start.inverse() * self.target), run.plane);
        let action = if run.moves < self.config.reset_every {
            policy.act(&s, None)
        } else {
            policy.act(&s, Some(&mut self.rng))
        };
        run.moves += 1;
        self.total_moves += 1;
        self.log().moves = run.moves;
        let next = within_reach(&run.start, self.target * increment(&action));
        // A move lasts one period, as in training.
        Step::Move(self.glide_over(next, 1))
    }

    /// The next pose of `poses`, or `Done` when the frame at the last is read.
    fn step_poses(
        &mut self,
        poses: &mut Poses,
        frame: u64,
        keep: impl FnOnce(&mut ProtocolLog, u64),
    ) -> Step {
        if std::mem::take(&mut poses.due) {
            keep(&mut self.log(), frame);
        }
        match poses.poses.pop_front() {
            Some(next) => {
                poses.due = true;
                Step::Move(self.glide_to(next))
            }
            None => Step::Done,
        }
    }

    fn step_intercostal(
        &mut self,
        ic: &mut Intercostal,
        reading: &LiverReading,
        frame: u64,
    ) -> Step {
        match ic {
            Intercostal::Candidates { base, next } => {
                let candidates = intercostal_candidates();
                if *next > 0 {
                    let liver_share = reading.seg_shares()[1];
                    let probability = reading.intercostal_probability;
                    self.log().intercostal_candidates.push(IntercostalReading {
                        frame,
                        probability,
                        liver_share,
                    });
                    let chosen = if probability > self.config.intercostal_threshold {
                        self.log().intercostal_accepted = Some(*next - 1);
                        Some(*next - 1)
                    } else if *next == candidates.len() {
                        // None accepted: the largest liver area's.
                        let log = self.log();
                        let best = log
                            .intercostal_candidates
                            .iter()
                            .enumerate()
                            .max_by(|a, b| a.1.liver_share.total_cmp(&b.1.liver_share))
                            .map_or(0, |(i, _)| i);
                        Some(best)
                    } else {
                        None
                    };
                    if let Some(i) = chosen {
                        let centre = candidate_pose(base, &candidates[i]);
                        let poses = self.fan(&centre);
                        *ic = Intercostal::Fan {
                            centre,
                            poses,
                            space: 0,
                        };
                        return self.step_intercostal(ic, reading, frame);
                    }
                }
                let to = candidate_pose(base, &candidates[*next]);
                *next += 1;
                Step::Move(self.glide_to(to))
            }
            Intercostal::Fan {
                centre,
                poses,
                space,
            } => match self.step_poses(poses, frame, |log, f| log.fan_frames.push(f)) {
                Step::Done if *space == 0 => {
                    let second = Translation3::new(-self.config.second_space_m, 0.0, 0.0) * *centre;
                    *centre = second;
                    *poses = self.fan(&second);
                    *space = 1;
                    self.step_poses(poses, frame, |_, _| {})
                }
                step => step,
            },
        }
    }

    fn on_frame(&mut self, reading: &LiverReading, frame: u64, time_s: f64) -> Decision {
        self.log().probabilities = reading.plane_probabilities;
        self.last_reading = Some(reading.clone());
        self.now_s = time_s;
        loop {
            if self.active.is_none() {
                let Some(stage) = self.pending.pop_front() else {
                    self.done = true;
                    let mut log = self.log();
                    log.stage = None;
                    log.finished_s = Some(time_s);
                    return Decision::one(Action::hold(self.pressing_force_n));
                };
                self.active = self.begin(stage, time_s);
                continue;
            }
            let mut active = self.active.take().expect("checked");
            let step = match &mut active {
                Active::Plane(run) => self.step_plane(run, reading, frame, time_s),
                Active::Sweep(poses) => {
                    self.step_poses(poses, frame, |log, f| log.sweep_frames.push(f))
                }
                Active::Intercostal(ic) => self.step_intercostal(ic, reading, frame),
            };
            match step {
                Step::Move(decision) => {
                    self.active = Some(active);
                    return decision;
                }
                Step::Done => {}
            }
        }
    }
}

impl Policy for LiverProtocol {
    fn name(&self) -> &str {
        "liver_protocol"
    }

    fn reset(&mut self, context: &EpisodeContext) {
        self.target = context.world_from_probe;
        self.pressing_force_n = context.pressing_force_n;
        self.rng = ChaCha8Rng::seed_from_u64(context.seed ^ 0x11fe_9207);
        self.pending = stages().into();
        self.active = None;
        self.plane1_end = None;
        self.last_frame = None;
        self.done = false;
        self.last_reading = None;
        self.newest_frame = None;
        self.kept = Default::default();
        self.last_move = None;
        self.total_moves = 0;
        self.resync = false;
        *self.log() = ProtocolLog::default();
    }

    fn act(&mut self, observation: &Observation) -> Decision {
        let hold = Decision::one(Action::hold(self.pressing_force_n));
        if self.done {
            return hold;
        }
        if std::mem::take(&mut self.resync) {
            self.target = observation.sensed.world_from_probe;
        }
        let Some(frame) = observation.unseen_ultrasound(&mut self.last_frame) else {
            return hold;
        };
        let reading = self
            .perception
            .read(&frame.pixels, frame.width, frame.height);
        if let Some(r) = &self.reconstruction {
            r.insert(
                &frame.pixels,
                frame.width,
                frame.height,
                &reading,
                &observation.sensed.world_from_probe,
            );
        }
        let (index, time_s) = (frame.index, frame.time_s);
        self.newest_frame = observation.ultrasound.clone();
        self.on_frame(&reading, index, time_s)
    }

    /// The probe is where the operator left it: the next moves start from there, and the part under
    /// way goes on (its moves so far still count).
    fn resume(&mut self) {
        self.resync = true;
    }

    fn explain(&self) -> Option<Explanation> {
        let finished = self.finished();
        let log = self.log();
        let activity = match &finished {
            Some(why) => why.clone(),
            None => self.activity(&log),
        };
        Some(Explanation {
            plan: self.last_move.clone(),
            activity,
            finished,
            classes: self.last_reading.as_ref().map_or_else(Vec::new, classes),
            segmentation: self.last_reading.as_ref().map(|r| LabelMap {
                side: r.seg_side,
                labels: r.seg.clone(),
                names: SEG_NAMES.iter().map(|n| n.to_string()).collect(),
            }),
            progress: Some(Progress {
                parts: stages().into_iter().map(|s| self.part(s, &log)).collect(),
                moves: log.moves,
                moves_limit: matches!(self.active, Some(Active::Plane(_)))
                    .then_some(self.config.moves_per_plane),
                total_moves: self.total_moves,
            }),
            body_plan: Some(body_plan(&self.region)),
            ..Explanation::default()
        })
    }

    fn finished(&self) -> Option<String> {
        // (Called with the log unlocked: `explain` asks it first.)
        self.done.then(|| {
            let log = self.log();
            let found = log.planes.iter().filter(|p| p.found).count();
            format!(
                "protocol done: {found} of {} planes found",
                log.planes.len()
            )
        })
    }
}

/// Switches of the controller the protocol runs under (the evaluation's ablations).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct ControlSwitches {
    /// The probe's z follows the contact normal estimated from the F/T wrench.
    pub normal_alignment: bool,
    /// More force while the patient breathes in.
    pub inspiration_force_increase: bool,
}

impl Default for ControlSwitches {
    fn default() -> Self {
        Self {
            normal_alignment: true,
            inspiration_force_increase: true,
        }
    }
}

/// What one protocol run gives back.
#[derive(Debug)]
pub struct ProtocolRun {
    pub outcome: crate::decide::PolicyOutcome,
    pub log: ProtocolLog,
    pub region: ScanRegion,
    /// The frames the protocol read, compounded with its own segmentation of the liver.
    pub reconstruction: sono_imaging::reconstruct::Reconstruction,
}

/// The protocol ready to run on a subject: the region planned for it, the protocol and its log, and
/// the scenario whose contact routine hands over at plane 1's start.
#[derive(Debug)]
pub struct ProtocolSetup {
    pub protocol: LiverProtocol,
    pub scenario: crate::scenario::Scenario,
    pub region: ScanRegion,
    pub log: Arc<Mutex<ProtocolLog>>,
    /// Every frame the protocol reads, compounded ([`LiverProtocol::compound_into`]).
    pub reconstruction: crate::reconstruct::LiveReconstruction,
}

/// Sets the protocol up on `subject` (episode `seed`): the region planned from the overhead camera
/// with `detector`, the shipped plane policies, the controller `switches`.
pub fn prepare_protocol(
    subject: &sono_sim::subject::Subject,
    seed: u64,
    detector: &sono_policies::body::BodyDetector,
    perception: Arc<LiverPerception>,
    switches: ControlSwitches,
) -> anyhow::Result<ProtocolSetup> {
    use crate::plane_search::{contact_scenario, planned_region};
    use anyhow::Context;
    let region = planned_region(subject, seed, detector)?;
    let first = stages()
        .into_iter()
        .find_map(|s| match s {
            Stage::Plane(p) => region.search_start(p).map(|start| (p, *start)),
            _ => None,
        })
        .with_context(|| format!("subject {}: no plane has a start", subject.id))?;
    let mut scenario = contact_scenario(&region, first.0, &first.1, seed)?;
    scenario.normal_alignment = switches.normal_alignment;
    if !switches.inspiration_force_increase {
        scenario.breathing.force_boost_n = 0.0;
    }
    let log = Arc::new(Mutex::new(ProtocolLog::default()));
    let reconstruction =
        crate::reconstruct::LiveReconstruction::over_abdomen(subject, &scenario.probe)?;
    let mut protocol = LiverProtocol::new(
        region.clone(),
        perception,
        PlanePolicies::shipped()?,
        ProtocolConfig::default(),
        Arc::clone(&log),
    );
    protocol.compound_into(reconstruction.clone());
    Ok(ProtocolSetup {
        protocol,
        scenario,
        region,
        log,
        reconstruction,
    })
}

/// Runs the protocol on `subject` (episode `seed`), set up by [`prepare_protocol`]: the contact
/// routine at plane 1's start, then the protocol through the decision door until it finishes (or
/// `max_driven_s`).
pub fn run_protocol(
    subject: sono_sim::subject::Subject,
    seed: u64,
    detector: &sono_policies::body::BodyDetector,
    perception: Arc<LiverPerception>,
    switches: ControlSwitches,
    max_driven_s: f64,
) -> anyhow::Result<ProtocolRun> {
    let setup = prepare_protocol(&subject, seed, detector, perception, switches)?;
    let outcome = crate::plane_search::run_liver_decider(
        Box::new(setup.protocol),
        setup.scenario,
        subject,
        seed,
        max_driven_s,
    )?;
    let log = setup
        .log
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
        .clone();
    let reconstruction = setup.reconstruction.lock().clone();
    Ok(ProtocolRun {
        outcome,
        log,
        region: setup.region,
        reconstruction,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::region::{BodyLandmarks, RegionConfig, plan_region};
    use nalgebra::Point3;
    use sono_policies::sac::SacConfig;

    /// A flat box body (as the region's tests use) and its region.
    fn box_region() -> ScanRegion {
        let mut cloud = Vec::new();
        for i in 0..=100 {
            for j in 0..=60 {
                cloud.push(Point3::new(i as f64 * 0.005, -0.15 + j as f64 * 0.005, 0.2));
            }
        }
        let landmarks = BodyLandmarks {
            xiphoid_m: Point3::new(0.4, 0.0, 0.2),
            navel_m: Point3::new(0.2, 0.0, 0.2),
        };
        plan_region(&landmarks, &cloud, &RegionConfig::default()).unwrap()
    }

    fn protocol() -> (LiverProtocol, Arc<Mutex<ProtocolLog>>) {
        protocol_with_features(4)
    }

    /// The protocol with toy policies over `features` perception features (the shipped perception's
    /// own count, for a protocol that reads frames).
    fn protocol_with_features(features: usize) -> (LiverProtocol, Arc<Mutex<ProtocolLog>>) {
        let config = SacConfig::new(crate::plane_search::state_dim(features), 5).with_hidden(8);
        let policies = PlanePolicies((0..8).map(|i| Sac::new(config.clone(), i)).collect());
        let log = Arc::new(Mutex::new(ProtocolLog::default()));
        let perception = Arc::new(LiverPerception::shipped().unwrap());
        let mut p = LiverProtocol::new(
            box_region(),
            perception,
            policies,
            ProtocolConfig::default(),
            Arc::clone(&log),
        );
        p.reset(&EpisodeContext {
            task: sono_decide::Task::Liver,
            subject: "box".into(),
            seed: 3,
            start_s: 0.0,
            dt_s: 0.001,
            decision_period_s: 0.1,
            world_from_probe: box_region().start_pose(1).unwrap(),
            pressing_force_n: 8.0,
        });
        (p, log)
    }

    /// A reading: `plane`'s probability `p` (the rest on class 0), the intercostal probability and the
    /// liver's share of the segmentation.
    fn reading(plane: u8, p: f64, intercostal: f64, liver: f64) -> LiverReading {
        let mut plane_probabilities = [0.0; PLANE_CLASSES];
        plane_probabilities[0] = 1.0 - p;
        plane_probabilities[usize::from(plane)] += p;
        let cells = 100;
        let liver_cells = (liver * cells as f64).round() as usize;
        LiverReading {
            plane_probabilities,
            intercostal_probability: intercostal,
            seg: (0..cells).map(|i| u8::from(i < liver_cells)).collect(),
            seg_side: 10,
            features: vec![0.0; 4],
        }
    }

    /// Drives the protocol frame by frame with `read(stage, frame)` until it finishes; returns the
    /// stages in the order they ran and the decisions made.
    fn drive(
        p: &mut LiverProtocol,
        log: &Arc<Mutex<ProtocolLog>>,
        mut read: impl FnMut(Option<Stage>, u64) -> LiverReading,
    ) -> (Vec<Stage>, usize) {
        let mut order = Vec::new();
        let mut decisions = 0;
        for frame in 0..5000 {
            let stage = log.lock().unwrap().stage;
            let r = read(stage, frame);
            let d = p.on_frame(&r, frame, frame as f64 * 0.1);
            decisions += 1;
            if let Some(s) = log.lock().unwrap().stage
                && order.last() != Some(&s)
            {
                order.push(s);
            }
            assert!(!d.actions.is_empty());
            if p.done {
                return (order, decisions);
            }
        }
        panic!("the protocol never finished");
    }

    #[test]
    fn the_protocol_runs_its_parts_in_order_and_stops_each_plane_by_its_rules() {
        // Nothing ever found: every plane takes its 20 moves, the intercostal search reads all 25
        // candidates and fans twice at the largest liver area (candidate 7 here).
        let (mut p, log) = protocol();
        let (order, _) = drive(&mut p, &log, |stage, frame| {
            let liver = match stage {
                Some(Stage::IntercostalSearch) => {
                    let n = log.lock().unwrap().intercostal_candidates.len();
                    if n == 7 { 0.6 } else { 0.1 }
                }
                _ => 0.1,
            };
            let _ = frame;
            reading(1, 0.0, 0.0, liver)
        });
        assert_eq!(order, stages());
        let l = log.lock().unwrap().clone();
        assert_eq!(l.planes.len(), 8);
        for (r, plane) in l.planes.iter().zip(1..) {
            assert_eq!(r.plane, plane);
            assert!(!r.found);
            assert_eq!(r.moves, 20, "plane {plane}");
            assert!(r.frame.is_some(), "the best-rated frame is kept");
        }
        assert_eq!(l.sweep_frames.len(), 7);
        assert_eq!(l.intercostal_candidates.len(), 25);
        assert_eq!(l.intercostal_accepted, None);
        assert_eq!(l.fan_frames.len(), 14, "two fans of 7 poses");
        assert!(l.finished_s.is_some());
        assert!(p.finished().is_some());

        // Each plane shows at its start: found with no move; the classifier accepts candidate 3.
        let (mut p, log) = protocol();
        let (order, _) = drive(&mut p, &log, |stage, _| match stage {
            Some(Stage::Plane(n)) => reading(n, 0.9, 0.0, 0.1),
            Some(Stage::IntercostalSearch) => {
                let n = log.lock().unwrap().intercostal_candidates.len();
                reading(7, 0.0, if n == 3 { 0.9 } else { 0.1 }, 0.1)
            }
            _ => reading(1, 0.0, 0.0, 0.1),
        });
        assert_eq!(order, stages());
        let l = log.lock().unwrap().clone();
        assert!(l.planes.iter().all(|r| r.found && r.moves == 0));
        assert_eq!(l.intercostal_accepted, Some(3));
        assert_eq!(l.intercostal_candidates.len(), 4);

        // Below the confidence (0.8) is not found; the best-rated frame is the one kept.
        let (mut p, log) = protocol();
        drive(&mut p, &log, |stage, frame| match stage {
            Some(Stage::Plane(n)) => reading(n, if frame % 7 == 0 { 0.75 } else { 0.3 }, 0.0, 0.1),
            _ => reading(1, 0.0, 0.0, 0.1),
        });
        let l = log.lock().unwrap().clone();
        for r in &l.planes {
            assert!(!r.found && r.moves == 20);
            assert_eq!(
                r.frame.unwrap() % 7,
                0,
                "plane {}: frame {:?}",
                r.plane,
                r.frame
            );
            assert!((r.probability - 0.75).abs() < 1e-12);
        }
    }

    /// An observation of the probe at `world_from_probe` with a frame `index` of grey level `grey`.
    fn observation(world_from_probe: Isometry3<f64>, index: u64, grey: u8) -> Observation {
        let sensed = sono_decide::Sensed {
            time_s: index as f64 * 0.1,
            q_rad: sono_sim::robot::model::JointVector::zeros(),
            world_from_probe,
            ft_raw_sensor: sono_sim::ft_sensor::Wrench::ZERO,
            wrench_probe: None,
            contact: None,
            inspiration: None,
        };
        let frame = sono_decide::UltrasoundImage {
            time_s: index as f64 * 0.1,
            index,
            width: 192,
            height: 128,
            pixels: vec![grey; 192 * 128],
        };
        Observation::new(sensed, Some(Arc::new(frame)), None)
    }

    #[test]
    fn the_protocol_explains_its_progress_and_goes_on_from_where_an_operator_left_the_probe() {
        let features = LiverPerception::shipped()
            .unwrap()
            .read(&[0; 64], 8, 8)
            .features
            .len();
        let (mut p, _log) = protocol_with_features(features);
        let start = box_region().start_pose(1).unwrap();
        // The first frame glides to plane 1's start; then policy moves, each frame a new one.
        for k in 0..4 {
            p.act(&observation(start, k, 40 + 10 * k as u8));
        }
        let e = p.explain().unwrap();
        let progress = e.progress.as_ref().unwrap();
        assert_eq!(progress.parts.len(), stages().len());
        assert_eq!(progress.parts[0].name, "plane 1");
        assert_eq!(progress.parts[0].state, PartState::Running);
        assert!(
            progress.parts[1..]
                .iter()
                .all(|q| q.state == PartState::Pending)
        );
        assert_eq!(progress.parts.iter().filter(|q| q.goal).count(), 8);
        assert_eq!((progress.moves, progress.moves_limit), (3, Some(20)));
        assert_eq!(progress.total_moves, 3);
        assert!(
            e.activity.contains("plane 1: policy move 3 of 20"),
            "{}",
            e.activity
        );
        // The kept frame's thumbnail: the best-rated frame so far, its sides scaled to 96 px.
        let t = progress.parts[0].thumbnail.as_ref().unwrap();
        assert_eq!((t.width, t.height), (THUMBNAIL_PX, 64));
        assert!(t.frame >= 1 && t.frame <= 3);
        assert!(t.pixels.iter().all(|&g| g == 40 + 10 * t.frame as u8));
        // The classifier's ten readings, the segmentation, the region with its points.
        assert_eq!(e.classes.len(), PLANE_CLASSES + 1);
        assert_eq!(e.classes[3].name, "plane 3");
        let total: f64 = e.classes[..PLANE_CLASSES]
            .iter()
            .map(|c| c.probability)
            .sum();
        assert!((total - 1.0).abs() < 1e-4, "{total}");
        let seg = e.segmentation.as_ref().unwrap();
        assert_eq!(seg.labels.len(), seg.side * seg.side);
        assert_eq!(seg.names.len(), SEG_NAMES.len());
        let plan = e.body_plan.as_ref().unwrap();
        assert_eq!(plan.outline_world_m, box_region().outline_m);
        let names: Vec<&str> = plan
            .points_world_m
            .iter()
            .map(|(n, _)| n.as_str())
            .collect();
        assert_eq!(
            names,
            [
                "xiphoid",
                "navel",
                "1",
                "2",
                "3",
                "4",
                "5",
                "6",
                "7",
                "8",
                "intercostal"
            ]
        );
        assert!(
            e.plan
                .as_ref()
                .is_some_and(|m| m.world_from_probe.len() == 2)
        );

        // An operator moved the probe 2 cm and handed back: the next move starts from there.
        let moved = Isometry3::translation(0.0, 0.02, 0.0) * p.target;
        p.resume();
        let d = p.act(&observation(moved, 4, 90));
        let from = e.plan.as_ref().unwrap().world_from_probe[1];
        let step = d.actions.iter().fold(moved, |t, a| t * a.probe_delta);
        assert!((p.target.translation.vector - step.translation.vector).norm() < 1e-9);
        assert!((from.translation.vector - moved.translation.vector).norm() > 0.019);
        assert_eq!(
            p.explain().unwrap().progress.unwrap().moves,
            4,
            "its moves still count"
        );
    }

    #[test]
    fn a_plane_resets_to_its_start_after_ten_moves() {
        let (mut p, log) = protocol();
        let start = box_region().start_pose(1).unwrap();
        // The glide to the start, ten moves, the glide back, then the eleventh move.
        let mut targets = Vec::new();
        for frame in 0..13 {
            p.on_frame(&reading(1, 0.0, 0.0, 0.1), frame, frame as f64 * 0.1);
            targets.push(p.target);
        }
        assert_eq!(log.lock().unwrap().moves, 11);
        let at = |t: &Isometry3<f64>| (t.translation.vector - start.translation.vector).norm();
        assert!(at(&targets[0]) < 1e-12, "first to the start");
        assert!(
            at(&targets[11]) < 1e-12,
            "back at the start after ten moves"
        );
        assert!(
            at(&targets[10]) > 0.0 || at(&targets[12]) > 0.0,
            "the moves move it"
        );
    }

    #[test]
    fn the_intercostal_candidates_are_the_papers_25() {
        let c = intercostal_candidates();
        assert_eq!(c.len(), 25);
        let shifts = c.iter().filter(|o| o.rotation.angle() == 0.0).count();
        assert_eq!(shifts, 10, "5 vertical and 5 lateral");
        let about = |axis: Vector3<f64>| {
            c.iter()
                .filter(|o| {
                    o.rotation
                        .axis()
                        .is_some_and(|a| a.dot(&axis).abs() > 0.999)
                })
                .count()
        };
        assert_eq!(about(Vector3::z()), 5);
        assert_eq!(about(Vector3::y()), 10);
        // A shift is in the world, a turn in the probe's frame.
        let base = box_region().start_pose(7).unwrap();
        let shifted = candidate_pose(&base, &c[1]);
        assert!(
            (shifted.translation.vector - base.translation.vector - Vector3::new(0.006, 0.0, 0.0))
                .norm()
                < 1e-12
        );
        let turned = candidate_pose(&base, &c[10]);
        assert!(
            (turned.rotation * Vector3::z() - base.rotation * Vector3::z()).norm() < 1e-12,
            "about the beam"
        );
    }
}
