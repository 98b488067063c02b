//! A chunk model as a decision maker: every decision period it reads the new frame through the
//! landmark encoder (whose features are the model's ultrasound input, and whose detection drives the
//! guidance and the stop), keeps the last two steps' features, and when the executed part of the last
//! chunk has run it plans the next: DDIM-10 for the denoiser (guided toward centring the artery),
//! one forward pass for BC. It returns one action per decision, so that the scan's end is checked at
//! every frame. Nothing here reads the simulation's truth. In the app it plans on a worker thread
//! ([`Policy::decide_off_loop`]) while the last chunk's tail keeps executing.
//!
//! **Guidance** (interpretation.md): the imaging relation is linear (a lateral probe displacement moves
//! the artery by the same distance in the image), so the gradient of the centring objective with
//! respect to the lateral pose increments is constant: each DDIM step shifts every action's lateral
//! increment by `scale x offset / executed actions / DDIM steps` (normalised), where `offset` is the
//! artery's lateral distance from the image centre as the encoder reads it. Scale 1 asks the executed
//! part to correct the whole offset; 0 is no guidance.

use std::collections::VecDeque;
use std::path::Path;
use std::sync::Arc;

use burn::prelude::*;
use nalgebra::{Isometry3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sono_decide::{
    Action, Decision, EpisodeContext, Explanation, Observation, PlannedPath, Policy,
};

use super::features::{ACTION_DIM, action_from_vector, step_features};
use super::model::{BcNet, ChunkModelConfig, ChunkNet, Method};
use crate::PolicyError;
use crate::diffusion::Unet;
use crate::encoder::{Detector, Landmarks};
use crate::manifest::Manifest;
use crate::watch::{ScanWatch, WatchConfig};

/// The trained network.
#[derive(Debug)]
enum Net {
    Diffusion(Box<Unet>),
    Bc(BcNet),
}

/// A loaded chunk model: network, configuration and manifest.
#[derive(Debug)]
pub struct ChunkModel {
    net: Net,
    pub config: ChunkModelConfig,
    pub manifest: Manifest,
    device: Device,
}

impl ChunkModel {
    /// The model of `weights`, read through its manifest (which must describe `model`); errors name
    /// the file.
    pub fn load(weights: &Path, model: &str) -> Result<Self, PolicyError> {
        let manifest_path = Manifest::path_for(weights);
        let manifest = Manifest::load(&manifest_path)?;
        let config: ChunkModelConfig = manifest.config_of(model, &manifest_path)?;
        config.check().map_err(|reason| PolicyError::Manifest {
            path: manifest_path.clone(),
            reason,
        })?;
        let device = Device::flex();
        let bad = |e: burn::store::RecordError| PolicyError::Weights {
            path: weights.to_path_buf(),
            reason: e.to_string(),
        };
        let _init = crate::train::init_lock();
        let net = match config.method {
            Method::Diffusion => Net::Diffusion(Box::new(
                config
                    .unet()
                    .init(&device)
                    .try_load_file(weights)
                    .map_err(bad)?,
            )),
            Method::Bc => Net::Bc(
                config
                    .bc()
                    .init(&device)
                    .try_load_file(weights)
                    .map_err(bad)?,
            ),
        };
        Ok(Self {
            net,
            config,
            manifest,
            device,
        })
    }

    /// The shipped weights of `model` (`policies/weights/MODEL.bpk`).
    pub fn shipped(model: &str) -> Result<Self, PolicyError> {
        Self::load(&crate::weights::path(model), model)
    }

    /// A chunk `[ACTION_DIM][horizon]` (denormalised actions) for a normalised conditioning.
    fn plan(
        &self,
        cond: Vec<f32>,
        guidance_norm: Option<f32>,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Action> {
        let c = &self.config;
        let h = c.shape.horizon;
        let cond = Tensor::<2>::from_data(TensorData::new(cond, [1, c.cond_dim()]), &self.device);
        let guidance = guidance_norm.map(|g| {
            let mut v = vec![0.0f32; ACTION_DIM * h];
            v[..h].fill(g / c.inference_steps as f32);
            Tensor::<3>::from_data(TensorData::new(v, [1, ACTION_DIM, h]), &self.device)
        });
        let chunk = match &self.net {
            Net::Diffusion(u) => u.sample(cond, c, rng, guidance.as_ref()),
            Net::Bc(b) => b.sample(cond, c, rng, None),
        };
        let v = crate::floats(chunk);
        (0..h)
            .map(|k| {
                let a: Vec<f32> = (0..ACTION_DIM).map(|d| v[d * h + k]).collect();
                action_from_vector(&c.normaliser.denormalise_action(&a))
            })
            .collect()
    }
}

/// The lateral shift of each action (m, probe x) that moves the artery seen at `lateral_share` of an
/// image `image_width_m` wide by `scale` of its offset from the centre over `executed` actions. The
/// image's lateral axis is the probe's x (as the servo steers): an artery right of centre (share above
/// one half) asks for a move along +x.
pub fn guidance_shift_m(
    scale: f64,
    lateral_share: f64,
    image_width_m: f64,
    executed: usize,
) -> f64 {
    scale * (lateral_share - 0.5) * image_width_m / executed.max(1) as f64
}

/// What the last plan was made from: the normalised conditioning and the guidance shift, kept so that
/// the trainee can ask for other samples of the same plan.
#[derive(Clone, Debug)]
struct PlanInput {
    cond: Vec<f32>,
    guidance_norm: Option<f32>,
    world_from_probe: Isometry3<f64>,
    time_s: f64,
}

/// UltraDP or BC driving the probe.
#[derive(Debug)]
pub struct ChunkPolicy {
    name: String,
    model: Arc<ChunkModel>,
    detector: Arc<Detector>,
    image_width_m: f64,
    /// Guidance scale in use (the manifest's, or 0 with guidance off).
    pub guidance_scale: f64,
    watch: ScanWatch,
    history: VecDeque<Vec<f32>>,
    queue: VecDeque<Action>,
    world_from_start: Option<Isometry3<f64>>,
    rng: ChaCha8Rng,
    pressing_force_n: f64,
    /// The plan being executed, what it was made from, and the guidance's shift in it (m per action).
    plan: Option<(PlannedPath, PlanInput, f64)>,
    /// Other samples drawn for the trainee so far (each draw's own seed).
    samples_drawn: u64,
    seed: u64,
    /// Plan on a worker thread ([`Policy::decide_off_loop`]): the plan being computed, and the rest
    /// of the last chunk, which keeps executing meanwhile.
    off_loop: bool,
    pending: Option<Pending>,
    tail: VecDeque<Action>,
}

/// A plan being computed on a worker thread.
#[derive(Debug)]
struct Pending {
    /// (In a mutex only because a policy is `Sync`; one thread ever reads it.)
    result: std::sync::Mutex<std::sync::mpsc::Receiver<Vec<Action>>>,
    input: PlanInput,
    guidance_m: f64,
    /// Decisions made since it was asked for: the new chunk's first actions belong to that time.
    decisions_since: usize,
}

impl ChunkPolicy {
    /// `name` drives with `model`; `guidance` switches UltraDP's guidance (at the manifest's scale)
    /// on or off; the image is `image_width_m` wide.
    pub fn new(
        name: &str,
        model: Arc<ChunkModel>,
        detector: Arc<Detector>,
        image_width_m: f64,
        guidance: bool,
    ) -> Self {
        let scale = if guidance && model.config.method == Method::Diffusion {
            model.config.guidance_scale
        } else {
            0.0
        };
        Self::with_scale(name, model, detector, image_width_m, scale)
    }

    /// As [`ChunkPolicy::new`] with an explicit guidance scale (the validation sweep).
    pub fn with_scale(
        name: &str,
        model: Arc<ChunkModel>,
        detector: Arc<Detector>,
        image_width_m: f64,
        guidance_scale: f64,
    ) -> Self {
        Self {
            name: name.to_string(),
            model,
            detector,
            image_width_m,
            guidance_scale,
            watch: ScanWatch::new(WatchConfig::default()),
            history: VecDeque::new(),
            queue: VecDeque::new(),
            world_from_start: None,
            rng: ChaCha8Rng::seed_from_u64(0),
            pressing_force_n: 5.0,
            plan: None,
            samples_drawn: 0,
            seed: 0,
            off_loop: false,
            pending: None,
            tail: VecDeque::new(),
        }
    }

    /// The plan being executed.
    pub fn plan(&self) -> Option<&PlannedPath> {
        self.plan.as_ref().map(|(p, _, _)| p)
    }

    pub fn seen(&self) -> Option<Landmarks> {
        self.watch.seen()
    }

    /// The guidance's lateral shift per action (m) for what the encoder sees now.
    fn guidance_m(&self) -> f64 {
        self.watch.artery().map_or(0.0, |a| {
            guidance_shift_m(
                self.guidance_scale,
                a.lateral_share,
                self.image_width_m,
                self.model.config.execute,
            )
        })
    }

    /// What the next plan is made from: the normalised history and the guidance for what the
    /// encoder sees now (and that guidance in m per action).
    fn plan_input(&self, observation: &Observation) -> (PlanInput, f64) {
        let c = &self.model.config;
        let n = &c.normaliser;
        let oldest = self.history.front().cloned().unwrap_or_default();
        let cond: Vec<f32> = (0..c.shape.history)
            .flat_map(|k| {
                // Too short a history repeats its oldest step, as training pads.
                let missing = c.shape.history - self.history.len().min(c.shape.history);
                let step = if k < missing {
                    &oldest
                } else {
                    &self.history[k - missing]
                };
                n.observation(step, &c.inputs)
            })
            .collect();
        let guidance_m = self.guidance_m();
        let guidance_norm =
            (guidance_m != 0.0).then(|| (guidance_m / f64::from(n.action_half_range[0])) as f32);
        let input = PlanInput {
            cond,
            guidance_norm,
            world_from_probe: observation.sensed.world_from_probe,
            time_s: observation.time_s(),
        };
        (input, guidance_m)
    }

    /// Plans now, on this thread (the headless runner: simulated time waits, deterministically).
    fn replan(&mut self, observation: &Observation) {
        let (input, guidance_m) = self.plan_input(observation);
        let actions = self
            .model
            .plan(input.cond.clone(), input.guidance_norm, &mut self.rng);
        self.install(actions, input, guidance_m, 0);
    }

    /// Asks a worker thread for the next plan (the app: the loop never waits for the denoiser).
    fn request_plan(&mut self, observation: &Observation) {
        let (input, guidance_m) = self.plan_input(observation);
        let (send, result) = std::sync::mpsc::channel();
        let model = self.model.clone();
        let (cond, guidance) = (input.cond.clone(), input.guidance_norm);
        let mut rng = ChaCha8Rng::seed_from_u64(rand::RngCore::next_u64(&mut self.rng));
        let spawned = std::thread::Builder::new()
            .name("chunk-plan".into())
            .spawn(move || {
                // The policy may have moved on (reset, resumed): then nobody waits for this plan.
                let _ = send.send(model.plan(cond, guidance, &mut rng));
            });
        match spawned {
            Ok(_) => {
                self.pending = Some(Pending {
                    result: std::sync::Mutex::new(result),
                    input,
                    guidance_m,
                    decisions_since: 0,
                });
            }
            // No thread to be had: plan here rather than not at all.
            Err(_) => self.replan(observation),
        }
    }

    /// Takes a plan: its first `skip` actions belong to time already passed; the executed part after
    /// them is queued, the rest kept as the tail.
    fn install(&mut self, actions: Vec<Action>, input: PlanInput, guidance_m: f64, skip: usize) {
        let execute = self.model.config.execute;
        self.queue = actions
            .iter()
            .take(execute)
            .skip(skip.min(execute))
            .copied()
            .collect();
        self.tail = actions.iter().skip(execute).copied().collect();
        self.plan = Some((Self::path(&input, &actions, execute), input, guidance_m));
    }

    /// The world poses a chunk planned from `input` passes through, `executed` of its actions run.
    fn path(input: &PlanInput, actions: &[Action], executed: usize) -> PlannedPath {
        let mut pose = input.world_from_probe;
        let mut world_from_probe = vec![pose];
        world_from_probe.extend(actions.iter().map(|a| {
            pose *= a.probe_delta;
            pose
        }));
        PlannedPath {
            planned_at_s: input.time_s,
            world_from_probe,
            executed,
        }
    }
}

impl Policy for ChunkPolicy {
    fn name(&self) -> &str {
        &self.name
    }

    fn reset(&mut self, context: &EpisodeContext) {
        self.watch.reset(context);
        self.history.clear();
        self.queue.clear();
        self.world_from_start = None;
        self.rng = ChaCha8Rng::seed_from_u64(context.seed ^ 0x00_0d_1f_f0_5e);
        self.pressing_force_n = context.pressing_force_n;
        self.plan = None;
        self.samples_drawn = 0;
        self.seed = context.seed;
        self.pending = None;
        self.tail.clear();
    }

    fn act(&mut self, observation: &Observation) -> Decision {
        self.watch.look(&self.detector, observation);
        let pose = observation.sensed.world_from_probe;
        if self.watch.check(observation.time_s(), &pose).is_some() {
            return Decision::one(Action::hold(self.pressing_force_n));
        }
        let start = *self.world_from_start.get_or_insert(pose);
        let us = (!self.watch.features().is_empty()).then(|| self.watch.features());
        let step = step_features(observation, us, &start);
        self.history.push_back(step);
        while self.history.len() > self.model.config.shape.history {
            self.history.pop_front();
        }
        if !self.off_loop {
            if self.queue.is_empty() {
                self.replan(observation);
            }
            let action = self
                .queue
                .pop_front()
                .unwrap_or_else(|| Action::hold(self.pressing_force_n));
            return Decision::one(action);
        }
        // Off the loop: a finished plan is taken as it lands; meanwhile the last chunk's tail runs.
        if let Some(p) = &self.pending {
            let landed = match p.result.lock() {
                Ok(r) => r.try_recv(),
                Err(poisoned) => poisoned.into_inner().try_recv(),
            };
            match landed {
                Ok(actions) => {
                    let p = self.pending.take().expect("a pending plan");
                    self.install(actions, p.input, p.guidance_m, p.decisions_since);
                }
                Err(std::sync::mpsc::TryRecvError::Empty) => {}
                Err(std::sync::mpsc::TryRecvError::Disconnected) => self.pending = None,
            }
        }
        if self.queue.is_empty() && self.pending.is_none() {
            self.request_plan(observation);
        }
        if let Some(p) = &mut self.pending {
            p.decisions_since += 1;
        }
        let action = self
            .queue
            .pop_front()
            .or_else(|| self.tail.pop_front())
            .unwrap_or_else(|| Action::hold(self.pressing_force_n));
        Decision::one(action)
    }

    fn finished(&self) -> Option<String> {
        self.watch.finished()
    }

    fn explain(&self) -> Option<Explanation> {
        let guidance_m = self.plan.as_ref().map_or(0.0, |(_, _, g)| *g);
        let activity = match (&self.plan, self.watch.finished()) {
            (_, Some(why)) => format!("stopped: {why}"),
            (None, None) => "waiting for the first frame".into(),
            (Some((p, _, _)), None) => format!(
                "executing {} of a {}-action chunk planned at {:.1} s{}",
                p.executed,
                p.world_from_probe.len() - 1,
                p.planned_at_s,
                if self.guidance_scale > 0.0 {
                    format!(
                        "; guidance x{} shifts each action {:+.2} mm",
                        self.guidance_scale,
                        guidance_m * 1e3
                    )
                } else {
                    String::new()
                }
            ),
        };
        Some(Explanation {
            seen: self.watch.seen_landmarks(),
            plan: self.plan().cloned(),
            guidance_probe_m: (self.guidance_scale > 0.0 && self.plan.is_some())
                .then(|| Vector3::new(guidance_m, 0.0, 0.0)),
            activity,
            finished: self.watch.finished(),
            samples_plans: self.model.config.method != Method::Bc,
            ..Explanation::default()
        })
    }

    /// Other DDIM samples from the last plan's conditioning and guidance, each with its own seed
    /// (drawn from the episode's seed and a count, never from the policy's stream); BC regresses one
    /// chunk, so it has none.
    fn sample_plans(&mut self, n: usize) -> Vec<PlannedPath> {
        if self.model.config.method == Method::Bc {
            return Vec::new();
        }
        let Some((_, input, _)) = &self.plan else {
            return Vec::new();
        };
        let input = input.clone();
        let mut plans = Vec::with_capacity(n);
        for _ in 0..n {
            self.samples_drawn += 1;
            let mut rng = ChaCha8Rng::seed_from_u64(
                self.seed ^ 0x5a_4d_91_e3 ^ self.samples_drawn.wrapping_mul(0x9e37_79b9_7f4a_7c15),
            );
            let actions = self
                .model
                .plan(input.cond.clone(), input.guidance_norm, &mut rng);
            plans.push(Self::path(&input, &actions, self.model.config.execute));
        }
        plans
    }

    fn resume(&mut self) {
        self.queue.clear();
        self.tail.clear();
        self.pending = None;
        self.history.clear();
    }

    /// Plans on a worker thread from now on: the loop never waits for the denoiser, and the rest
    /// of the last chunk keeps executing until the new one lands (its first actions, for the
    /// decisions that passed meanwhile, are skipped). When the plan lands depends on the machine, so
    /// only the app does this; the headless runner plans inline, deterministically.
    fn decide_off_loop(&mut self) {
        self.off_loop = true;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ultradp::features::{Inputs, Normaliser, STEP_FEATURES};

    fn config(method: Method) -> ChunkModelConfig {
        let normaliser = Normaliser {
            observation_mean: vec![0.0; STEP_FEATURES],
            observation_std: vec![1.0; STEP_FEATURES],
            action_mid: vec![0.0; ACTION_DIM],
            action_half_range: vec![1e-3; ACTION_DIM],
        };
        let mut c = ChunkModelConfig::new(method, Inputs::ALL, normaliser);
        c.channels = vec![8, 16];
        c.bc_hidden = 16;
        c.bc_layers = 1;
        c
    }

    fn untrained(method: Method) -> ChunkModel {
        let config = config(method);
        let device = Device::flex();
        let _init = crate::train::init_lock();
        let net = match method {
            Method::Diffusion => Net::Diffusion(Box::new(config.unet().init(&device))),
            Method::Bc => Net::Bc(config.bc().init(&device)),
        };
        ChunkModel {
            net,
            manifest: manifest(&config),
            config,
            device,
        }
    }

    fn manifest(config: &ChunkModelConfig) -> Manifest {
        Manifest::untrained("ultradp", serde_json::to_value(config).unwrap())
    }

    fn cond(model: &ChunkModel) -> Vec<f32> {
        (0..model.config.cond_dim())
            .map(|k| (k as f32 * 0.37).sin())
            .collect()
    }

    fn lateral_mm(actions: &[Action]) -> Vec<f64> {
        actions
            .iter()
            .map(|a| a.probe_delta.translation.vector.x * 1e3)
            .collect()
    }

    #[test]
    fn the_guidance_shift_points_at_the_artery() {
        assert!(guidance_shift_m(1.0, 0.7, 0.038, 8) > 0.0);
        assert!(guidance_shift_m(1.0, 0.3, 0.038, 8) < 0.0);
        assert!(guidance_shift_m(0.0, 0.7, 0.038, 8).abs() < 1e-15);
        // Scale 1: the executed actions together correct the whole offset (7.6 mm).
        let per_action = guidance_shift_m(1.0, 0.7, 0.038, 8);
        assert!((per_action * 8.0 - 0.0076).abs() < 1e-12);
    }

    #[test]
    fn guidance_moves_the_lateral_actions_toward_the_artery_and_sampling_is_seeded() {
        let model = untrained(Method::Diffusion);
        let plan = |guidance: Option<f32>, seed: u64| {
            model.plan(cond(&model), guidance, &mut ChaCha8Rng::seed_from_u64(seed))
        };
        let free = lateral_mm(&plan(None, 3));
        assert_eq!(free, lateral_mm(&plan(None, 3)), "same seed, same chunk");
        assert_ne!(
            free,
            lateral_mm(&plan(None, 4)),
            "another seed, another chunk"
        );
        // A shift of 0.3 (normalised: 0.3 mm) in all toward +x and toward -x, spread over the DDIM steps.
        let right = lateral_mm(&plan(Some(0.3), 3));
        let left = lateral_mm(&plan(Some(-0.3), 3));
        for k in 0..free.len() {
            assert!(
                right[k] > free[k] && left[k] < free[k],
                "action {k}: {} {} {}",
                left[k],
                free[k],
                right[k]
            );
        }
        // Over the chunk the shifts add up to more than the last DDIM step's own (0.03 mm), though
        // the untrained denoiser's clipping holds many actions at the range's edge.
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let last_step_mm = 0.3 / model.config.inference_steps as f64;
        assert!(
            mean(&right) - mean(&free) > last_step_mm,
            "{right:?} vs {free:?}"
        );
    }

    #[test]
    fn bad_weights_and_manifests_are_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let weights = dir.path().join("ultradp.bpk");
        let model = untrained(Method::Diffusion);
        std::fs::write(&weights, b"not a burn file").unwrap();
        model.manifest.save(&Manifest::path_for(&weights)).unwrap();
        let err = ChunkModel::load(&weights, "ultradp")
            .unwrap_err()
            .to_string();
        assert!(err.contains("ultradp.bpk"), "{err}");
        // A manifest for another model.
        let err = ChunkModel::load(&weights, "bc").unwrap_err().to_string();
        assert!(err.contains("ultradp.json") && err.contains("bc"), "{err}");
        // Weights of a BC network under a diffusion manifest.
        let bc = untrained(Method::Bc);
        let Net::Bc(net) = &bc.net else {
            unreachable!()
        };
        net.clone().save_file(&weights).unwrap();
        let err = ChunkModel::load(&weights, "ultradp")
            .unwrap_err()
            .to_string();
        assert!(err.contains("ultradp.bpk"), "{err}");
        // No weights at all.
        let err = ChunkModel::load(&dir.path().join("missing.bpk"), "ultradp")
            .unwrap_err()
            .to_string();
        assert!(err.contains("missing.json"), "{err}");
    }
}
