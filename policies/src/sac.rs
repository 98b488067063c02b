//! Soft actor-critic (Haarnoja et al. 2018, with automatic entropy tuning), as the abdominal paper
//! trains one policy per standard plane: a tanh-Gaussian actor, twin Q networks on (state, action)
//! with Polyak-averaged target copies, and a learned temperature that holds the policy's entropy
//! near a target (-dim A). Pure over its inputs: the environment, the replay buffer's contents and the
//! seeded random streams decide every update, so a run repeats for a seed.

use burn::module::Param;
use burn::nn::{Linear, LinearConfig, Relu};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use burn::tensor::activation::softplus;
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::PolicyError;
use crate::checkpoint::{file_error, save_module};

#[derive(Config, Debug, PartialEq)]
pub struct SacConfig {
    pub state_dim: usize,
    pub action_dim: usize,
    #[config(default = 256)]
    pub hidden: usize,
    #[config(default = 2)]
    pub hidden_layers: usize,
    /// The paper's learning rates (policy and Q 1e-4); the temperature's is SAC's usual 3e-4.
    #[config(default = 1e-4)]
    pub actor_lr: f64,
    #[config(default = 1e-4)]
    pub critic_lr: f64,
    #[config(default = 3e-4)]
    pub alpha_lr: f64,
    /// Polyak coefficient of the target critics (the paper's soft update 5e-3).
    #[config(default = 5e-3)]
    pub tau: f64,
    /// The discount: paths are 11 steps long (the paper's), so a horizon of about ten steps. Measured on
    /// the toy plane of `tests/sac.rs`: 0.9 reaches the plane from every start after 800 updates,
    /// 0.99 from none after 3800 (with the temperature starting at 1).
    #[config(default = 0.9)]
    pub gamma: f64,
    #[config(default = 256)]
    pub batch: usize,
    /// The temperature's start: 0.1, since the rewards are of order 1 and a start at 1 lets the
    /// entropy bonus swamp them for thousands of updates (the toy plane again).
    #[config(default = 0.1)]
    pub initial_alpha: f64,
    /// The entropy target; `None`: -action_dim (the paper's).
    pub target_entropy: Option<f64>,
}

impl SacConfig {
    fn target_entropy(&self) -> f64 {
        self.target_entropy.unwrap_or(-(self.action_dim as f64))
    }
}

/// Bounds of the actor's log standard deviation.
const LOG_STD_MIN: f32 = -5.0;
const LOG_STD_MAX: f32 = 2.0;

#[derive(Module, Debug)]
pub struct Mlp {
    layers: Vec<Linear>,
    act: Relu,
}

impl Mlp {
    fn new(input: usize, hidden: usize, layers: usize, output: usize, device: &Device) -> Self {
        let mut dims = vec![input];
        dims.extend(std::iter::repeat_n(hidden, layers));
        dims.push(output);
        Self {
            layers: dims
                .windows(2)
                .map(|w| LinearConfig::new(w[0], w[1]).init(device))
                .collect(),
            act: Relu::new(),
        }
    }

    fn forward(&self, mut x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                x = self.act.forward(x);
            }
        }
        x
    }
}

/// The policy: the mean and log standard deviation of a Gaussian whose sample, squashed by tanh, is
/// the action in [-1, 1]^A.
#[derive(Module, Debug)]
pub struct Actor {
    net: Mlp,
    action_dim: usize,
}

impl Actor {
    fn new(c: &SacConfig, device: &Device) -> Self {
        Self {
            net: Mlp::new(
                c.state_dim,
                c.hidden,
                c.hidden_layers,
                2 * c.action_dim,
                device,
            ),
            action_dim: c.action_dim,
        }
    }

    /// Mean and log standard deviation `[B, A]` each.
    fn forward(&self, states: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let out = self.net.forward(states);
        let a = self.action_dim;
        let mean = out.clone().narrow(1, 0, a);
        let log_std = out.narrow(1, a, a).clamp(LOG_STD_MIN, LOG_STD_MAX);
        (mean, log_std)
    }

    /// Reparameterised actions `[B, A]` for standard-normal `noise` `[B, A]`, with their log
    /// probabilities `[B, 1]` (the tanh's change of variables included).
    fn sample(&self, states: Tensor<2>, noise: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let (mean, log_std) = self.forward(states);
        let u = mean + log_std.clone().exp() * noise.clone();
        let gauss =
            (noise.powf_scalar(2.0) * -0.5 - log_std - 0.5 * (2.0 * std::f32::consts::PI).ln())
                .sum_dim(1);
        // log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2 u)), stable for large |u|.
        let squash = ((u.clone().neg() + std::f32::consts::LN_2) - softplus(u.clone() * -2.0, 1.0))
            .mul_scalar(2.0)
            .sum_dim(1);
        (u.tanh(), gauss - squash)
    }

    /// The deterministic action (the mean, squashed) of one state.
    pub fn act_mean(&self, state: &[f32], device: &Device) -> Vec<f32> {
        let (mean, _) = self.forward(row(state, device));
        crate::floats(mean.tanh())
    }
}

/// One Q network on (state, action).
#[derive(Module, Debug)]
pub struct Critic {
    net: Mlp,
}

impl Critic {
    fn forward(&self, states: Tensor<2>, actions: Tensor<2>) -> Tensor<2> {
        self.net.forward(Tensor::cat(vec![states, actions], 1))
    }
}

/// The twin critics.
#[derive(Module, Debug)]
pub struct Critics {
    q1: Critic,
    q2: Critic,
}

impl Critics {
    fn new(c: &SacConfig, device: &Device) -> Self {
        let one = || Critic {
            net: Mlp::new(
                c.state_dim + c.action_dim,
                c.hidden,
                c.hidden_layers,
                1,
                device,
            ),
        };
        Self {
            q1: one(),
            q2: one(),
        }
    }

    /// The smaller of the two estimates `[B, 1]`.
    fn min(&self, states: Tensor<2>, actions: Tensor<2>) -> Tensor<2> {
        let q1 = self.q1.forward(states.clone(), actions.clone());
        let q2 = self.q2.forward(states, actions);
        q1.min_pair(q2)
    }
}

#[derive(Module, Debug)]
struct Temperature {
    log_alpha: Param<Tensor<1>>,
}

fn row(v: &[f32], device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(v.to_vec(), [1, v.len()]), device)
}

/// Transitions kept for training: a ring of `capacity`, sampled uniformly.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayBuffer {
    pub state_dim: usize,
    pub action_dim: usize,
    pub capacity: usize,
    states: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_states: Vec<f32>,
    /// 1 where the episode ended at the next state (no bootstrapping past it).
    dones: Vec<f32>,
    next: usize,
}

/// One transition.
#[derive(Clone, Debug, PartialEq)]
pub struct Transition<'a> {
    pub state: &'a [f32],
    pub action: &'a [f32],
    pub reward: f64,
    pub next_state: &'a [f32],
    /// The next state is terminal (a success), not merely the end of the path.
    pub done: bool,
}

impl ReplayBuffer {
    pub fn new(state_dim: usize, action_dim: usize, capacity: usize) -> Self {
        Self {
            state_dim,
            action_dim,
            capacity: capacity.max(1),
            states: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            next_states: Vec::new(),
            dones: Vec::new(),
            next: 0,
        }
    }

    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    pub fn push(&mut self, t: &Transition) {
        assert_eq!(t.state.len(), self.state_dim, "state size");
        assert_eq!(t.action.len(), self.action_dim, "action size");
        let (s, a) = (self.state_dim, self.action_dim);
        if self.len() < self.capacity {
            self.states.extend_from_slice(t.state);
            self.actions.extend_from_slice(t.action);
            self.rewards.push(t.reward as f32);
            self.next_states.extend_from_slice(t.next_state);
            self.dones.push(f32::from(u8::from(t.done)));
        } else {
            let i = self.next;
            self.states[i * s..(i + 1) * s].copy_from_slice(t.state);
            self.actions[i * a..(i + 1) * a].copy_from_slice(t.action);
            self.rewards[i] = t.reward as f32;
            self.next_states[i * s..(i + 1) * s].copy_from_slice(t.next_state);
            self.dones[i] = f32::from(u8::from(t.done));
        }
        self.next = (self.next + 1) % self.capacity;
    }

    /// `n` transitions drawn uniformly (with replacement): states, actions, rewards, next states,
    /// dones as tensors on `device`.
    fn sample(&self, n: usize, rng: &mut impl Rng, device: &Device) -> Batch {
        let picks: Vec<usize> = (0..n).map(|_| rng.random_range(0..self.len())).collect();
        let gather = |v: &[f32], w: usize| -> Tensor<2> {
            let data: Vec<f32> = picks
                .iter()
                .flat_map(|&i| v[i * w..(i + 1) * w].iter().copied())
                .collect();
            Tensor::from_data(TensorData::new(data, [n, w]), device)
        };
        Batch {
            states: gather(&self.states, self.state_dim),
            actions: gather(&self.actions, self.action_dim),
            rewards: gather(&self.rewards, 1),
            next_states: gather(&self.next_states, self.state_dim),
            dones: gather(&self.dones, 1),
        }
    }
}

struct Batch {
    states: Tensor<2>,
    actions: Tensor<2>,
    rewards: Tensor<2>,
    next_states: Tensor<2>,
    dones: Tensor<2>,
}

/// One update's figures.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct UpdateLog {
    pub critic_loss: f64,
    pub actor_loss: f64,
    pub alpha: f64,
    /// The batch's mean of -log pi (the policy's entropy estimate).
    pub entropy: f64,
}

/// A SAC learner: the networks, their optimisers and the temperature.
pub struct Sac {
    pub config: SacConfig,
    actor: Actor,
    critics: Critics,
    targets: Critics,
    temperature: Temperature,
    actor_opt: ModuleOptimizer,
    critic_opt: ModuleOptimizer,
    alpha_opt: ModuleOptimizer,
    device: Device,
    pub updates: usize,
}

impl std::fmt::Debug for Sac {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Sac")
            .field("config", &self.config)
            .field("updates", &self.updates)
            .finish_non_exhaustive()
    }
}

/// Standard-normal noise `[rows, cols]` from `rng` (not the device's stream: a run's draws are its
/// own).
fn noise(rows: usize, cols: usize, rng: &mut impl Rng, device: &Device) -> Tensor<2> {
    let v: Vec<f32> = (0..rows * cols)
        .map(|_| rng.sample(StandardNormal))
        .collect();
    Tensor::from_data(TensorData::new(v, [rows, cols]), device)
}

impl Sac {
    /// A fresh learner, its networks initialised from `seed`.
    pub fn new(config: SacConfig, seed: u64) -> Self {
        let init = crate::train::init_lock();
        let device = crate::cpu(seed).autodiff();
        let actor = Actor::new(&config, &device);
        let critics = Critics::new(&config, &device);
        let temperature = Temperature {
            log_alpha: Param::from_tensor(Tensor::from_data(
                TensorData::new(vec![config.initial_alpha.ln() as f32], [1]),
                &device,
            )),
        };
        // Parameters initialise on first use: one pass makes them, under the lock.
        let s = Tensor::<2>::zeros([1, config.state_dim], &device);
        let _ = actor.forward(s.clone());
        let _ = critics.min(s, Tensor::zeros([1, config.action_dim], &device));
        drop(init);
        let targets = critics.valid();
        Self {
            actor_opt: AdamConfig::new().init(),
            critic_opt: AdamConfig::new().init(),
            alpha_opt: AdamConfig::new().init(),
            config,
            actor,
            critics,
            targets,
            temperature,
            device,
            updates: 0,
        }
    }

    pub fn alpha(&self) -> f64 {
        f64::from(crate::floats(self.temperature.log_alpha.val().inner())[0]).exp()
    }

    /// An action for `state`: sampled (exploring, noise from `rng`) or the mean.
    pub fn act(&self, state: &[f32], explore: Option<&mut dyn rand::RngCore>) -> Vec<f32> {
        let actor = self.actor.valid();
        let device = self.device.clone().inner();
        match explore {
            None => actor.act_mean(state, &device),
            Some(mut rng) => {
                let eps = noise(1, self.config.action_dim, &mut rng, &device);
                crate::floats(actor.sample(row(state, &device), eps).0)
            }
        }
    }

    /// The actor's parameter count.
    pub fn actor_params(&self) -> usize {
        self.actor.num_params()
    }

    /// The actor, for running without the learner.
    pub fn actor(&self) -> Actor {
        self.actor.valid()
    }

    /// One gradient step of the critics, the actor and the temperature on a batch from `buffer`, then
    /// the targets' Polyak step.
    pub fn update(&mut self, buffer: &ReplayBuffer, rng: &mut impl Rng) -> UpdateLog {
        let c = &self.config;
        let n = c.batch;
        let plain = self.device.clone().inner();
        let b = buffer.sample(n, rng, &self.device);
        let alpha = self.alpha();
        // The critics' target, without gradients: r + gamma (1 - done) (min Q'(s', a') - alpha log pi(a'|s')).
        let target = {
            let (a2, logp2) = self.actor.valid().sample(
                b.next_states.clone().inner(),
                noise(n, c.action_dim, rng, &plain),
            );
            let q2 = self.targets.min(b.next_states.clone().inner(), a2);
            let soft = q2 - logp2.mul_scalar(alpha);
            let not_done = b.dones.clone().inner().neg() + 1.0;
            (b.rewards.clone().inner() + soft * not_done * c.gamma).autodiff()
        };
        let q1 = self.critics.q1.forward(b.states.clone(), b.actions.clone());
        let q2 = self.critics.q2.forward(b.states.clone(), b.actions);
        let critic_loss =
            (q1 - target.clone()).powf_scalar(2.0).mean() + (q2 - target).powf_scalar(2.0).mean();
        let critic_value = f64::from(critic_loss.clone().into_scalar::<f32>());
        let grads = GradientsParams::from_grads(critic_loss.backward(), &self.critics);
        self.critics = self
            .critic_opt
            .step(c.critic_lr, self.critics.clone(), grads);

        // The actor against the updated critics (their parameters get gradients here too, unused).
        let (a, logp) = self
            .actor
            .sample(b.states.clone(), noise(n, c.action_dim, rng, &self.device));
        let q = self.critics.min(b.states, a);
        let actor_loss = (logp.clone().mul_scalar(alpha) - q).mean();
        let actor_value = f64::from(actor_loss.clone().into_scalar::<f32>());
        let logp_plain = logp.inner();
        let entropy = -f64::from(logp_plain.clone().mean().into_scalar::<f32>());
        let grads = GradientsParams::from_grads(actor_loss.backward(), &self.actor);
        self.actor = self.actor_opt.step(c.actor_lr, self.actor.clone(), grads);

        // The temperature: -(log alpha (log pi + target entropy)).mean().
        let gap = (logp_plain + c.target_entropy()).mean().autodiff();
        let alpha_loss = -(self.temperature.log_alpha.val().reshape([1]) * gap).mean();
        let grads = GradientsParams::from_grads(alpha_loss.backward(), &self.temperature);
        self.temperature = self
            .alpha_opt
            .step(c.alpha_lr, self.temperature.clone(), grads);

        self.targets = crate::average::blend(self.targets.clone(), &self.critics, 1.0 - c.tau);
        self.updates += 1;
        UpdateLog {
            critic_loss: critic_value,
            actor_loss: actor_value,
            alpha,
            entropy,
        }
    }

    /// Saves the actor's weights (what runs a trained policy) to `path`.
    pub fn save_actor(&self, path: &std::path::Path) -> Result<(), PolicyError> {
        save_module(&self.actor.valid(), path)
    }

    /// This learner with its actor's weights read from `path` (a trained policy to act with; errors
    /// name the file).
    pub fn with_actor_from(mut self, path: &std::path::Path) -> Result<Self, PolicyError> {
        self.actor = load_actor(&self.config, path, &self.device)?;
        Ok(self)
    }
}

/// The name of plane `plane`'s policy: its weights are `NAME.bpk`, its manifest `NAME.json`.
pub fn plane_model(plane: u8) -> String {
    format!("sac_plane{plane}")
}

/// A trained plane policy from `weights` and the manifest beside it (its configuration), ready to
/// act; errors name the file.
pub fn load_policy(weights: &std::path::Path, plane: u8) -> Result<Sac, PolicyError> {
    let manifest_path = crate::manifest::Manifest::path_for(weights);
    let manifest = crate::manifest::Manifest::load(&manifest_path)?;
    let config: SacConfig = manifest.config_of(&plane_model(plane), &manifest_path)?;
    Sac::new(config, manifest.seed).with_actor_from(weights)
}

/// Plane `plane`'s shipped policy (`policies/weights/sac_planeN.bpk`).
pub fn shipped_policy(plane: u8) -> Result<Sac, PolicyError> {
    load_policy(&crate::weights::path(&plane_model(plane)), plane)
}

/// Loads an actor of `config` from `path` (errors name the file).
pub fn load_actor(
    config: &SacConfig,
    path: &std::path::Path,
    device: &Device,
) -> Result<Actor, PolicyError> {
    let _init = crate::train::init_lock();
    Actor::new(config, device)
        .try_load_file(path)
        .map_err(|e| file_error(path)(e.to_string()))
}
