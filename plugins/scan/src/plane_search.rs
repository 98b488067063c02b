//! A liver plane's search as a reinforcement-learning environment (the abdominal paper's per-plane
//! SAC), run through the decision door with the real physics, controllers and imaging: the learner is
//! a [`Policy`] whose every decision is one environment step.
//!
//! - **State**: the liver perception's features of the newest frame, the probe's target pose relative
//!   to the plane's start (position in cm in the start's frame, and the rotation's quaternion: the
//!   paper's 7-D pose), and the plane's one-hot label.
//! - **Action** in [-1, 1]^5: a pose increment in the probe's frame, up to [`MAX_SHIFT_M`] along the
//!   array and across it and [`MAX_TURN_DEG`] about each axis. The move into the tissue is the force
//!   loop's, not the policy's (the paper's 7-D increment includes it; under force control it would
//!   only fight the controller).
//! - **Reward**: eq. 10 on the perception's reading (`sono_policies::plane_reward`): 1 when the target
//!   plane's probability passes 0.95 (the path ends there), else the weighted organ area's change.
//! - **Paths** of [`PATH_STEPS`] steps (the paper's maximum path length); then the probe goes back to
//!   the start, moved by up to 1 cm and turned by up to 5 deg (a new start each path), in steps no
//!   longer than a search step ([`return_steps`]), without frames or learning.
//! - The target stays within [`MAX_OFFSET_M`] and [`MAX_TILT_DEG`] of the start, as the paper's
//!   controller limits its targets.

use std::sync::{Arc, Condvar, Mutex};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sono_decide::{Action, Decision, EpisodeContext, Observation, Policy};
use sono_policies::liver::{LiverPerception, LiverReading, SEG_CLASSES};
use sono_policies::plane_reward::{OrganWeights, SUCCESS_PROBABILITY, reward};
use sono_policies::sac::{ReplayBuffer, Sac, Transition, UpdateLog};

/// Steps of a path before the probe goes back to the start (the paper's maximum path length).
pub const PATH_STEPS: usize = 11;
/// Largest shift per step along each of the probe's x and y (m), and turn per step about each axis.
pub const MAX_SHIFT_M: f64 = 0.003;
pub const MAX_TURN_DEG: f64 = 2.5;
/// How far the target may go from the start: distance (m) and angle (deg).
pub const MAX_OFFSET_M: f64 = 0.06;
pub const MAX_TILT_DEG: f64 = 35.0;
/// A new path's start: the plane's start moved by up to this much along the skin (m) and turned by up
/// to this much about each axis (deg).
pub const START_JITTER_M: f64 = 0.01;
pub const START_JITTER_DEG: f64 = 5.0;
/// The way back to the start: steps of one decision period each, none longer than
/// [`RETURN_SHIFT_M`] and [`RETURN_TURN_DEG`]. (With 5 mm and 4 deg search steps and a fixed
/// one-second way back, random actions passed the supervisor's 0.1 m/s limit in contact within a
/// minute; 4 mm and 3 deg steps still did after 80 s, and so did a way back in 5 mm and 4 deg steps
/// behind 3 mm and 2.5 deg search steps; 3 mm and 2.5 deg for both held over 1600 steps.)
pub const RETURN_SHIFT_M: f64 = MAX_SHIFT_M;
pub const RETURN_TURN_DEG: f64 = MAX_TURN_DEG;
pub const MAX_RETURN_STEPS: usize = 30;
/// Parts each step's move is spread over, one after another within its decision period: the target
/// glides instead of jumping (the paper's low-pass toward each ordered point). Under the hybrid
/// force-position controller a 3 mm jump of the target passed the supervisor's 0.1 m/s limit in
/// contact within 20 s of random actions.
pub const SUB_STEPS: usize = 5;
/// Action dimensions.
pub const ACTION_DIM: usize = 5;
/// Planes the label one-hot covers.
pub const PLANES: usize = 8;

/// The SAC state's size for perception features of `feature_dim`.
pub fn state_dim(feature_dim: usize) -> usize {
    feature_dim + 7 + PLANES
}

/// The state of a frame's reading at `start_from_target` while searching `plane` (1-8).
pub fn state(reading: &LiverReading, start_from_target: &Isometry3<f64>, plane: u8) -> Vec<f32> {
    let mut s = reading.features.clone();
    let t = start_from_target.translation.vector * 100.0;
    s.extend([t.x, t.y, t.z].map(|v| v as f32));
    let q = start_from_target.rotation.into_inner().coords;
    s.extend([q.x, q.y, q.z, q.w].map(|v| v as f32));
    s.extend((1..=PLANES as u8).map(|p| f32::from(u8::from(p == plane))));
    s
}

/// The pose increment (probe frame) of an action in [-1, 1]^5.
pub fn increment(action: &[f32]) -> Isometry3<f64> {
    let a = |i: usize| f64::from(action[i].clamp(-1.0, 1.0));
    let turn = MAX_TURN_DEG.to_radians();
    Isometry3::from_parts(
        Translation3::new(a(0) * MAX_SHIFT_M, a(1) * MAX_SHIFT_M, 0.0),
        UnitQuaternion::from_scaled_axis(Vector3::new(a(2), a(3), a(4)) * turn),
    )
}

/// `target` kept within reach of `start` ([`MAX_OFFSET_M`], [`MAX_TILT_DEG`]).
pub fn within_reach(start: &Isometry3<f64>, target: Isometry3<f64>) -> Isometry3<f64> {
    let rel = start.inverse() * target;
    let mut v = rel.translation.vector;
    if v.norm() > MAX_OFFSET_M {
        v *= MAX_OFFSET_M / v.norm();
    }
    let angle = rel.rotation.angle();
    let limit = MAX_TILT_DEG.to_radians();
    let rotation = if angle > limit {
        UnitQuaternion::identity().slerp(&rel.rotation, limit / angle)
    } else {
        rel.rotation
    };
    start * Isometry3::from_parts(Translation3::from(v), rotation)
}

/// The organ area (px of the frame) of each class in a reading of a `width x height` frame.
pub fn area_px(reading: &LiverReading, width: usize, height: usize) -> [f64; SEG_CLASSES] {
    let frame_px = (width * height) as f64;
    reading.seg_shares().map(|share| share * frame_px)
}

/// The actions that take the target from `from` to `to` (world) in `parts` equal parts, pressing with
/// `pressing_force_n`: each the increment between consecutive poses interpolated along the way, so
/// together they arrive exactly.
pub fn glide(
    from: &Isometry3<f64>,
    to: &Isometry3<f64>,
    parts: usize,
    pressing_force_n: f64,
) -> Vec<Action> {
    let parts = parts.max(1);
    let mut last = *from;
    (1..=parts)
        .map(|k| {
            let next = from.lerp_slerp(to, k as f64 / parts as f64);
            let delta = last.inverse() * next;
            last = next;
            Action::new(delta, pressing_force_n)
        })
        .collect()
}

/// A decision gliding from `from` to `to` over `periods` decision periods ([`SUB_STEPS`] parts each).
pub fn glide_decision(
    from: &Isometry3<f64>,
    to: &Isometry3<f64>,
    periods: usize,
    pressing_force_n: f64,
) -> Decision {
    Decision::chunk(
        glide(from, to, periods * SUB_STEPS, pressing_force_n),
        sono_decide::DECISION_PERIOD_S / SUB_STEPS as f64,
    )
}

/// How many decision periods `decision` lasts.
pub fn periods_of(decision: &Decision) -> u64 {
    let period_s = decision
        .action_period_s
        .unwrap_or(sono_decide::DECISION_PERIOD_S);
    ((decision.actions.len() as f64 * period_s / sono_decide::DECISION_PERIOD_S).round() as u64)
        .max(1)
}

/// Steps of the way back over `whole` (target from start): none longer than [`RETURN_SHIFT_M`] and
/// [`RETURN_TURN_DEG`].
pub fn return_steps(whole: &Isometry3<f64>) -> usize {
    let by_shift = whole.translation.vector.norm() / RETURN_SHIFT_M;
    let by_turn = whole.rotation.angle().to_degrees() / RETURN_TURN_DEG;
    (by_shift.max(by_turn).ceil() as usize).clamp(1, MAX_RETURN_STEPS)
}

/// What one step learned from, with the learner's last update.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SearchStats {
    pub steps: u64,
    pub paths: u64,
    /// Paths that reached the plane (probability above 0.95).
    pub successes: u64,
    /// Sum of the rewards.
    pub return_sum: f64,
    /// Wall time spent deciding: reading frames, acting and learning (s).
    pub decide_s: f64,
    pub last_update: Option<UpdateLog>,
}

/// The learner every subject's search shares: the SAC, its buffer and random stream, and each plane's
/// organ weights.
pub struct Learner {
    pub sac: Sac,
    pub buffer: ReplayBuffer,
    pub rng: ChaCha8Rng,
    /// Organ weights of planes 1-8 (index plane - 1).
    pub weights: Vec<OrganWeights>,
    /// Random actions before the policy acts and learns.
    pub warmup_steps: u64,
    /// Gradient updates per environment step.
    pub updates_per_step: usize,
    /// All environments' steps together.
    pub stats: SearchStats,
    /// Each environment's own ([`Turns`]; one entry when a single environment runs).
    pub env_stats: Vec<SearchStats>,
}

impl Learner {
    /// A learner that only acts ([`SearchMode::Act`] or [`SearchMode::Stay`]): `sac`'s actor (a trained
    /// policy), an empty buffer, and organ weights of one for every class (the reward is then only
    /// logged).
    pub fn acting(sac: Sac, seed: u64) -> Self {
        let (s, a) = (sac.config.state_dim, sac.config.action_dim);
        Self {
            sac,
            buffer: ReplayBuffer::new(s, a, 1),
            rng: learner_rng(seed),
            weights: vec![OrganWeights::from_mean_areas(&[1.0; SEG_CLASSES]); PLANES],
            warmup_steps: 0,
            updates_per_step: 0,
            stats: SearchStats::default(),
            env_stats: vec![SearchStats::default()],
        }
    }
}

impl std::fmt::Debug for Learner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Learner")
            .field("sac", &self.sac)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

/// The step before this one: what the policy saw and did.
#[derive(Clone, Debug)]
struct Last {
    state: Vec<f32>,
    action: Vec<f32>,
    area_px: f64,
}

/// What a search does with its steps.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SearchMode {
    /// Explore (random actions through the warm-up, then the stochastic policy) and learn.
    Learn,
    /// The policy's deterministic action, without learning (validation, evaluation).
    Act,
    /// No move: each path stays at its start (the baseline a policy is measured against).
    Stay,
}

/// Several environments' turns at one learner in a fixed order, so that a run with several is as
/// deterministic as a run with one. Each environment numbers its decisions (a way back of n steps
/// counts n); the decision numbered k of environment i comes after every (k', j) with k' < k or
/// k' = k and j < i. The environments simulate in parallel between their turns.
#[derive(Debug)]
pub struct Turns {
    next: Mutex<Vec<u64>>,
    changed: Condvar,
}

impl Turns {
    pub fn new(envs: usize) -> Arc<Self> {
        Arc::new(Self {
            next: Mutex::new(vec![0; envs]),
            changed: Condvar::new(),
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<u64>> {
        self.next
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Blocks until `env`'s next decision is the first of all.
    fn wait(&self, env: usize) {
        let mut next = self.lock();
        while next
            .iter()
            .enumerate()
            .any(|(j, &k)| (k, j) < (next[env], env))
        {
            next = self
                .changed
                .wait(next)
                .unwrap_or_else(std::sync::PoisonError::into_inner);
        }
    }

    /// `env`'s decision took `steps` of its numbering.
    fn advance(&self, env: usize, steps: u64) {
        self.lock()[env] += steps;
        self.changed.notify_all();
    }

    /// `env` begins a subject: the set-up before its first decision (planning, the contact routine:
    /// about 20 s simulated, 2 s here) counts [`SETUP_TURNS`], so the others go on meanwhile instead of
    /// waiting for it.
    pub fn begin_subject(&self, env: usize) {
        self.advance(env, SETUP_TURNS);
    }

    /// `env` makes no more decisions (its subjects are done, or its thread ends).
    pub fn finish(&self, env: usize) {
        self.lock()[env] = u64::MAX;
        self.changed.notify_all();
    }
}

/// What a subject's set-up counts in [`Turns`]: about the decisions another environment makes in the
/// wall time of one set-up.
pub const SETUP_TURNS: u64 = 100;

/// A search's place among parallel environments.
#[derive(Clone, Debug)]
pub struct Turn {
    pub turns: Arc<Turns>,
    pub env: usize,
}

/// One subject's plane search, learning as it goes (or only acting: [`SearchMode`]).
#[derive(Debug)]
pub struct PlaneSearch {
    learner: Arc<Mutex<Learner>>,
    /// Reads each frame before the search takes its turn (environments read in parallel).
    perception: Arc<LiverPerception>,
    plane: u8,
    mode: SearchMode,
    turn: Option<Turn>,
    /// The turn from the contact pose to the plane's start ([`ScanRegion::start_tilt`]).
    ///
    /// [`ScanRegion::start_tilt`]: crate::region::ScanRegion::start_tilt
    start_tilt: UnitQuaternion<f64>,
    /// Whether the probe has gone from the contact pose to the start.
    at_start: bool,
    /// Environment steps on this subject before the episode ends.
    steps_budget: u64,
    steps: u64,
    start: Isometry3<f64>,
    target: Isometry3<f64>,
    pressing_force_n: f64,
    path_step: usize,
    last: Option<Last>,
    /// The last frame index read (a step needs a new frame).
    last_frame: Option<u64>,
    done: bool,
}

impl PlaneSearch {
    pub fn new(
        learner: Arc<Mutex<Learner>>,
        perception: Arc<LiverPerception>,
        plane: u8,
        mode: SearchMode,
        steps_budget: u64,
        turn: Option<Turn>,
        start_tilt: UnitQuaternion<f64>,
    ) -> Self {
        Self {
            learner,
            perception,
            plane,
            mode,
            turn,
            start_tilt,
            at_start: false,
            steps_budget,
            steps: 0,
            start: Isometry3::identity(),
            target: Isometry3::identity(),
            pressing_force_n: 0.0,
            path_step: 0,
            last: None,
            last_frame: None,
            done: false,
        }
    }

    /// The way back to a new start near the plane's, in equal steps ([`return_steps`]).
    fn go_back(&mut self, rng: &mut ChaCha8Rng) -> Decision {
        let jitter = |rng: &mut ChaCha8Rng, r: f64| rng.random_range(-r..=r);
        let turn = START_JITTER_DEG.to_radians();
        let offset = Isometry3::from_parts(
            Translation3::new(
                jitter(rng, START_JITTER_M),
                jitter(rng, START_JITTER_M),
                0.0,
            ),
            UnitQuaternion::from_scaled_axis(Vector3::new(
                jitter(rng, turn),
                jitter(rng, turn),
                jitter(rng, turn),
            )),
        );
        let to = self.start * offset;
        let n = return_steps(&(self.target.inverse() * to));
        let decision = glide_decision(&self.target, &to, n, self.pressing_force_n);
        self.target = to;
        self.path_step = 0;
        self.last = None;
        decision
    }
}

impl Policy for PlaneSearch {
    fn name(&self) -> &str {
        "plane_search"
    }

    fn reset(&mut self, context: &EpisodeContext) {
        self.target = context.world_from_probe;
        self.start = self.target * Isometry3::from_parts(Translation3::identity(), self.start_tilt);
        self.at_start = false;
        self.pressing_force_n = context.pressing_force_n;
        self.path_step = 0;
        self.last = None;
    }

    fn act(&mut self, observation: &Observation) -> Decision {
        let hold = Decision::one(Action::hold(self.pressing_force_n));
        let Some(frame) = observation.unseen_ultrasound(&mut self.last_frame) else {
            return hold;
        };
        let started = std::time::Instant::now();
        let reading = self
            .perception
            .read(&frame.pixels, frame.width, frame.height);
        let read_s = started.elapsed().as_secs_f64();
        if let Some(t) = &self.turn {
            t.turns.wait(t.env);
        }
        let started = std::time::Instant::now();
        let learner = Arc::clone(&self.learner);
        let mut l = learner
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let before = l.stats;
        let decision = self.step(&mut l, &reading, frame.width, frame.height);
        l.stats.decide_s += read_s + started.elapsed().as_secs_f64();
        let env = self.turn.as_ref().map_or(0, |t| t.env);
        let after = l.stats;
        if let Some(own) = l.env_stats.get_mut(env) {
            own.steps += after.steps - before.steps;
            own.paths += after.paths - before.paths;
            own.successes += after.successes - before.successes;
            own.return_sum += after.return_sum - before.return_sum;
            own.decide_s += after.decide_s - before.decide_s;
            own.last_update = after.last_update;
        }
        drop(l);
        if let Some(t) = &self.turn {
            t.turns.advance(t.env, periods_of(&decision));
        }
        decision
    }

    fn finished(&self) -> Option<String> {
        self.done
            .then(|| format!("{} steps on this subject", self.steps))
    }
}

impl PlaneSearch {
    /// One environment step on a new frame.
    fn step(
        &mut self,
        l: &mut Learner,
        reading: &LiverReading,
        width: usize,
        height: usize,
    ) -> Decision {
        if !self.at_start {
            // From the contact pose to the first path's start.
            self.at_start = true;
            return self.go_back(&mut l.rng);
        }
        let weights = &l.weights[usize::from(self.plane - 1)];
        let area = weights.area(&area_px(reading, width, height));
        let probability = reading.plane_probabilities[usize::from(self.plane)];
        let state = state(reading, &(self.start.inverse() * self.target), self.plane);
        let reached = probability > SUCCESS_PROBABILITY;
        if let Some(last) = self.last.take() {
            let r = reward(probability, last.area_px, area);
            l.stats.steps += 1;
            l.stats.return_sum += r;
            if self.mode == SearchMode::Learn {
                l.buffer.push(&Transition {
                    state: &last.state,
                    action: &last.action,
                    reward: r,
                    next_state: &state,
                    done: reached,
                });
                if l.stats.steps >= l.warmup_steps {
                    for _ in 0..l.updates_per_step {
                        l.stats.last_update = Some(l.sac.update(&l.buffer, &mut l.rng));
                    }
                }
            }
            self.steps += 1;
            self.path_step += 1;
        }
        if self.steps >= self.steps_budget {
            self.done = true;
            return Decision::one(Action::hold(self.pressing_force_n));
        }
        if reached || self.path_step >= PATH_STEPS {
            l.stats.paths += 1;
            l.stats.successes += u64::from(reached);
            return self.go_back(&mut l.rng);
        }
        let action: Vec<f32> = match self.mode {
            SearchMode::Learn if l.stats.steps < l.warmup_steps => (0..ACTION_DIM)
                .map(|_| l.rng.random_range(-1.0..=1.0))
                .collect(),
            SearchMode::Learn => l.sac.act(&state, Some(&mut l.rng)),
            SearchMode::Act => l.sac.act(&state, None),
            SearchMode::Stay => vec![0.0; ACTION_DIM],
        };
        let next = within_reach(&self.start, self.target * increment(&action));
        let decision = glide_decision(&self.target, &next, 1, self.pressing_force_n);
        self.target = next;
        self.last = Some(Last {
            state,
            action,
            area_px: area,
        });
        decision
    }
}

/// Seeds a learner's random stream.
pub fn learner_rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ 0x5ac0_5ac0)
}

/// Each plane's organ weights: the perception's segmentation of frames of that plane (the frame
/// truth says which, as the paper's sonographers labelled theirs), `frames_per_plane` of them at
/// most, from `train` subjects `seeds`.
pub fn organ_weights(
    perception: &LiverPerception,
    seeds: std::ops::Range<u64>,
    frames_per_plane: usize,
) -> anyhow::Result<Vec<OrganWeights>> {
    let mut sum = vec![[0.0; SEG_CLASSES]; PLANES];
    let mut count = [0usize; PLANES];
    crate::liver_frames::for_each_liver_frame(
        sono_sim::subject::Split::Train,
        seeds,
        20,
        0x0a_5eed,
        |frame| {
            let plane = usize::from(frame.truth.liver_plane);
            if plane == 0 || count[plane - 1] >= frames_per_plane {
                return;
            }
            let reading = perception.read(&frame.pixels, frame.width, frame.height);
            for (s, a) in
                sum[plane - 1]
                    .iter_mut()
                    .zip(area_px(&reading, frame.width, frame.height))
            {
                *s += a;
            }
            count[plane - 1] += 1;
        },
        |_| {},
    )?;
    Ok(sum
        .iter()
        .zip(count)
        .map(|(s, n)| OrganWeights::from_mean_areas(&s.map(|a| a / n.max(1) as f64)))
        .collect())
}

/// What one subject's search does.
#[derive(Clone, Debug)]
pub struct SearchSpec {
    /// The standard plane (1-8).
    pub plane: u8,
    /// Environment steps on the subject.
    pub steps: u64,
    pub mode: SearchMode,
    /// Its turns among parallel environments (`None`: the only one).
    pub turn: Option<Turn>,
    /// What reads its frames (one per environment).
    pub perception: Arc<LiverPerception>,
}

/// One subject's search for `spec.steps` environment steps: the region planned from the overhead
/// camera with `detector`, the routine making contact at the plane's start ([`ScanRegion::start_pose`]'s
/// place and array direction), then the search through the decision door with only the frames it
/// reads formed.
///
/// [`ScanRegion::start_pose`]: crate::region::ScanRegion::start_pose
pub fn search_subject(
    learner: &Arc<Mutex<Learner>>,
    detector: &sono_policies::body::BodyDetector,
    subject: sono_sim::subject::Subject,
    seed: u64,
    spec: SearchSpec,
) -> anyhow::Result<crate::decide::PolicyOutcome> {
    let SearchSpec {
        plane,
        steps,
        mode,
        turn,
        perception,
    } = spec;
    use anyhow::Context;
    let region = planned_region(&subject, seed, detector)?;
    let no_start = || {
        let why: Vec<String> = region.missing.iter().map(ToString::to_string).collect();
        format!(
            "subject {}: no start for plane {plane} ({})",
            subject.id,
            why.join("; ")
        )
    };
    let start = region.search_start(plane).with_context(no_start)?;
    let scenario = contact_scenario(&region, plane, start, seed)?;
    let tilt = region.start_tilt(plane).with_context(no_start)?;
    if let Some(t) = &turn {
        t.turns.begin_subject(t.env);
    }
    let search = PlaneSearch::new(
        Arc::clone(learner),
        perception,
        plane,
        mode,
        steps,
        turn,
        tilt,
    );
    // A path of 11 steps and its way back take at most 4.1 s.
    let max_driven_s = steps as f64 * 0.4 + 5.0;
    run_liver_decider(Box::new(search), scenario, subject, seed, max_driven_s)
}

/// The scan region of `subject` (episode `seed`), planned from the overhead camera's frame with the
/// body keypoints `detector` finds: what the liver decision makers know of the body.
pub fn planned_region(
    subject: &sono_sim::subject::Subject,
    seed: u64,
    detector: &sono_policies::body::BodyDetector,
) -> anyhow::Result<crate::region::ScanRegion> {
    use crate::region::{LandmarkSource, RegionConfig, plan_from_overhead, planning_world};
    use anyhow::Context;
    let world = planning_world(subject.clone(), seed)?;
    let (region, _) = plan_from_overhead(
        &world,
        LandmarkSource::Detected(detector),
        seed,
        &RegionConfig::default(),
    )
    .with_context(|| format!("subject {}: no scan region", subject.id))?;
    Ok(region)
}

/// The protocol's scenario (`liver_protocol`, episode `seed`) with the routine making contact at
/// `start`, plane `plane`'s search start, the array held the way that plane's view is held.
pub fn contact_scenario(
    region: &crate::region::ScanRegion,
    plane: u8,
    start: &crate::region::StartPoint,
    seed: u64,
) -> anyhow::Result<crate::scenario::Scenario> {
    let mut scenario = crate::task::liver_protocol_scenario(seed)?;
    scenario.landmark = crate::scenario::Landmark::SkinAbove {
        x_m: start.skin.position_m.x,
        y_m: start.skin.position_m.y,
    };
    scenario.routine.array_axis_world = region.array_axis(plane).into();
    Ok(scenario)
}

/// Runs a liver decision maker (a plane search or the protocol) on `subject` under `scenario` through
/// the decision door until it finishes or `max_driven_s`: only the frames its decisions read are
/// formed, and no wrist camera's (they read none).
pub fn run_liver_decider(
    policy: Box<dyn Policy>,
    scenario: crate::scenario::Scenario,
    subject: sono_sim::subject::Subject,
    seed: u64,
    max_driven_s: f64,
) -> anyhow::Result<crate::decide::PolicyOutcome> {
    let active = crate::decide::ActiveDecider::policy(
        policy,
        sono_decide::Task::Liver,
        subject.id.clone(),
        seed,
        sono_decide::DECISION_PERIOD_S,
    )
    .frames_for_decisions_only()
    .without_wrist_camera();
    Ok(crate::decide::run_decider_in(
        sono_decide::Task::Liver,
        scenario,
        subject,
        active,
        max_driven_s,
        None,
    )?
    .0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actions_move_the_probe_by_at_most_the_step_and_the_target_stays_in_reach() {
        let full = increment(&[1.0, -1.0, 0.0, 0.0, 1.0]);
        assert!((full.translation.vector.norm() - MAX_SHIFT_M * 2f64.sqrt()).abs() < 1e-12);
        assert!((full.rotation.angle().to_degrees() - MAX_TURN_DEG).abs() < 1e-9);
        // Out of range is clamped.
        assert_eq!(
            increment(&[5.0, 0.0, 0.0, 0.0, 0.0]),
            increment(&[1.0, 0.0, 0.0, 0.0, 0.0])
        );
        let start = Isometry3::translation(0.3, 0.1, 0.2);
        let far = start
            * Isometry3::from_parts(
                Translation3::new(0.2, 0.0, 0.0),
                UnitQuaternion::from_scaled_axis(Vector3::new(1.2, 0.0, 0.0)),
            );
        let kept = start.inverse() * within_reach(&start, far);
        assert!((kept.translation.vector.norm() - MAX_OFFSET_M).abs() < 1e-12);
        assert!((kept.rotation.angle().to_degrees() - MAX_TILT_DEG).abs() < 1e-9);
        let near = start * increment(&[0.5; 5]);
        assert!(
            (within_reach(&start, near).translation.vector - near.translation.vector).norm()
                < 1e-15
        );
    }

    #[test]
    fn environments_take_their_turns_in_the_same_order_whatever_their_timing() {
        // Three environments, each with its own pace; a way back of 3 steps now and then, and a
        // subject's set-up at the start. The learner must see the merge of their numbered decisions.
        let order = |pace_us: [u64; 3]| {
            let turns = Turns::new(3);
            let seen = Mutex::new(Vec::new());
            std::thread::scope(|scope| {
                for (env, pace_us) in pace_us.into_iter().enumerate() {
                    let (turns, seen) = (&turns, &seen);
                    scope.spawn(move || {
                        turns.begin_subject(env);
                        for step in 0..20u64 {
                            std::thread::sleep(std::time::Duration::from_micros(
                                pace_us * (1 + step % 3),
                            ));
                            turns.wait(env);
                            let k = turns.lock()[env];
                            seen.lock().unwrap().push((k, env));
                            turns.advance(env, if step % 5 == 4 { 3 } else { 1 });
                        }
                        turns.finish(env);
                    });
                }
            });
            seen.into_inner().unwrap()
        };
        let a = order([50, 300, 900]);
        let b = order([900, 50, 300]);
        assert_eq!(a.len(), 60);
        assert_eq!(a, b);
        let mut sorted = a.clone();
        sorted.sort();
        assert_eq!(a, sorted, "decisions in (number, environment) order");
        assert_eq!(a[0], (SETUP_TURNS, 0));
    }

    #[test]
    fn a_glide_arrives_exactly_in_equal_parts() {
        let from = Isometry3::from_parts(
            Translation3::new(0.3, 0.1, 0.2),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.1, -0.2, 0.3)),
        );
        let to = from * increment(&[1.0, -0.5, 0.3, 1.0, -1.0]);
        let actions = glide(&from, &to, 5, 8.0);
        assert_eq!(actions.len(), 5);
        let end = actions.iter().fold(from, |p, a| p * a.probe_delta);
        assert!((end.translation.vector - to.translation.vector).norm() < 1e-12);
        assert!(end.rotation.angle_to(&to.rotation) < 1e-12);
        let first = actions[0].probe_delta;
        for a in &actions {
            assert!(
                (a.probe_delta.translation.vector.norm() - first.translation.vector.norm()).abs()
                    < 1e-6
            );
            assert!((a.probe_delta.rotation.angle() - first.rotation.angle()).abs() < 1e-9);
            assert!((a.pressing_force_n() - 8.0).abs() < 1e-12);
        }
        let d = glide_decision(&from, &to, 3, 8.0);
        assert_eq!(d.actions.len(), 3 * SUB_STEPS);
        assert_eq!(periods_of(&d), 3);
        assert_eq!(periods_of(&Decision::one(Action::hold(8.0))), 1);
    }

    #[test]
    fn the_way_back_takes_no_step_longer_than_its_limits() {
        assert_eq!(return_steps(&Isometry3::identity()), 1);
        assert_eq!(return_steps(&Isometry3::translation(0.02, 0.0, 0.0)), 7);
        let turned = Isometry3::rotation(Vector3::new(0.0, 10f64.to_radians(), 0.0));
        assert_eq!(return_steps(&turned), 4);
        assert_eq!(
            return_steps(&Isometry3::translation(1.0, 0.0, 0.0)),
            MAX_RETURN_STEPS
        );
    }

    #[test]
    fn the_state_holds_the_features_the_pose_and_the_plane() {
        let reading = LiverReading {
            plane_probabilities: [0.0; 9],
            intercostal_probability: 0.0,
            seg: vec![0; 4],
            seg_side: 2,
            features: vec![0.5; 3],
        };
        let s = state(&reading, &Isometry3::translation(0.01, -0.02, 0.0), 3);
        assert_eq!(s.len(), state_dim(3));
        assert_eq!(&s[..3], &[0.5; 3]);
        assert!((s[3] - 1.0).abs() < 1e-6 && (s[4] + 2.0).abs() < 1e-6);
        assert!((s[9] - 1.0).abs() < 1e-6, "the identity's w");
        let label: Vec<f32> = s[10..].to_vec();
        assert_eq!(label, vec![0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    }
}
