//! The decision makers a session can be given by name: the one place a new [`Policy`] is registered.
//!
//! [`PolicyRegistry::builtin`] lists what ships; a caller (a test, an evaluation, a user's own crate)
//! adds its own with [`PolicyRegistry::register`] and runs them through the same door.
//!
//! Shipped:
//! - `hold`: keeps the hand-over's pose and force (the floor of every comparison);
//! - `vs`: visual servoing on the shipped landmark encoder's detection (carotid;
//!   `sono_policies::servo`);
//! - `ultradp`: UltraDP's diffusion policy with its centring guidance, `ultradp-noguide` the same
//!   without guidance, `ultradp-no-wrench` and `ultradp-no-pose` the ablations trained without those
//!   inputs, `bc` the behaviour-cloning baseline (carotid; `sono_policies::ultradp`). Each needs its
//!   shipped weights (`policies/weights/`); without them the factory says which file is missing.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, OnceLock};

use anyhow::{Context, Result, anyhow, bail};
use sono_decide::{Action, Decision, EpisodeContext, Observation, Policy, Task};
use sono_imaging::views::LINEAR_PROBE;
use sono_policies::encoder::Detector;
use sono_policies::servo::{ServoConfig, VisualServo};
use sono_policies::ultradp::policy::{ChunkModel, ChunkPolicy};
use sono_sim::probe::{ProbeFace, ProbeSpec};

/// Makes a fresh policy for an episode of a task, or says why it cannot (weights that do not load, a
/// task the policy does not do).
pub type PolicyFactory = Box<dyn Fn(Task) -> Result<Box<dyn Policy>> + Send + Sync>;

/// Decision makers by name.
pub struct PolicyRegistry {
    factories: BTreeMap<String, PolicyFactory>,
}

impl PolicyRegistry {
    /// An empty registry.
    pub fn new() -> Self {
        Self {
            factories: BTreeMap::new(),
        }
    }

    /// The shipped decision makers.
    pub fn builtin() -> Self {
        let mut r = Self::new();
        r.register("hold", |_| Box::new(HoldContact::default()));
        r.register_fallible("vs", |task| {
            if task != Task::Carotid {
                bail!("`vs` scans the carotid only");
            }
            let servo = VisualServo::new(
                ServoConfig::for_width(carotid_image_width_m()?),
                shipped_detector()?,
            );
            Ok(Box::new(servo) as Box<dyn Policy>)
        });
        for (name, model, guidance) in CHUNK_POLICIES {
            r.register_fallible(name, move |task| {
                if task != Task::Carotid {
                    bail!("`{name}` scans the carotid only");
                }
                let policy = ChunkPolicy::new(
                    name,
                    shipped_chunk_model(model)?,
                    shipped_detector()?,
                    carotid_image_width_m()?,
                    guidance,
                );
                Ok(Box::new(policy) as Box<dyn Policy>)
            });
        }
        r
    }

    /// Adds (or replaces) `name`.
    pub fn register(
        &mut self,
        name: &str,
        factory: impl Fn(Task) -> Box<dyn Policy> + Send + Sync + 'static,
    ) -> &mut Self {
        self.register_fallible(name, move |task| Ok(factory(task)))
    }

    /// Adds (or replaces) `name`, made by a factory that can fail (it loads weights, say).
    pub fn register_fallible(
        &mut self,
        name: &str,
        factory: impl Fn(Task) -> Result<Box<dyn Policy>> + Send + Sync + 'static,
    ) -> &mut Self {
        self.factories.insert(name.to_string(), Box::new(factory));
        self
    }

    pub fn names(&self) -> Vec<&str> {
        self.factories.keys().map(String::as_str).collect()
    }

    /// A fresh `name` for `task`, or an error listing the known names. A chunk policy's name with
    /// `@S` (`ultradp@0.5`) runs it at guidance scale S instead of its manifest's (the sweep).
    pub fn make(&self, name: &str, task: Task) -> Result<Box<dyn Policy>> {
        if let Some((base, scale)) = name.split_once('@') {
            let Some((_, model, _)) = CHUNK_POLICIES.iter().find(|(n, _, _)| *n == base) else {
                bail!(
                    "`{name}`: only the chunk policies ({}) take a guidance scale",
                    chunk_names()
                );
            };
            let scale: f64 = scale
                .parse()
                .ok()
                .filter(|s: &f64| s.is_finite() && *s >= 0.0)
                .ok_or_else(|| {
                    anyhow!("`{name}`: the guidance scale must be a number, 0 or more")
                })?;
            if task != Task::Carotid {
                bail!("`{base}` scans the carotid only");
            }
            let policy = ChunkPolicy::with_scale(
                name,
                shipped_chunk_model(model)?,
                shipped_detector()?,
                carotid_image_width_m()?,
                scale,
            );
            return Ok(Box::new(policy));
        }
        match self.factories.get(name) {
            Some(f) => f(task).with_context(|| format!("policy `{name}`")),
            None => bail!(
                "unknown policy `{name}` (known: {})",
                self.names().join(", ")
            ),
        }
    }
}

impl Default for PolicyRegistry {
    fn default() -> Self {
        Self::builtin()
    }
}

impl std::fmt::Debug for PolicyRegistry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PolicyRegistry")
            .field("policies", &self.names())
            .finish()
    }
}

/// The shipped landmark encoder, loaded once per process and shared by every episode.
pub fn shipped_detector() -> Result<Arc<Detector>> {
    static SHIPPED: OnceLock<Result<Arc<Detector>, String>> = OnceLock::new();
    SHIPPED
        .get_or_init(|| Detector::shipped().map(Arc::new).map_err(|e| e.to_string()))
        .clone()
        .map_err(|e| anyhow!(e))
}

/// Why the registered policy `name` cannot run here, without loading anything: the shipped weights
/// (or their manifest) it needs that are missing, by path. `None` when every file is there (the
/// weights may still fail to load; `make` says so).
pub fn missing_weights(name: &str) -> Option<String> {
    let base = name.split_once('@').map_or(name, |(b, _)| b);
    let mut models = Vec::new();
    if base == "vs" {
        models.push(sono_policies::train::ENCODER_MODEL.to_string());
    }
    if let Some((_, model, _)) = CHUNK_POLICIES.iter().find(|(n, _, _)| *n == base) {
        models.extend([sono_policies::train::ENCODER_MODEL, model].map(String::from));
    }
    missing_models(&models)
}

/// Which of the shipped `models` (their weights or manifests) are missing, by path; `None` when every
/// file is there.
pub fn missing_models(models: &[String]) -> Option<String> {
    let missing: Vec<String> = models
        .iter()
        .flat_map(|m| {
            let weights = sono_policies::weights::path(m);
            [
                sono_policies::manifest::Manifest::path_for(&weights),
                weights,
            ]
        })
        .filter(|p| !p.exists())
        .map(|p| p.display().to_string())
        .collect();
    (!missing.is_empty()).then(|| format!("not trained here: missing {}", missing.join(", ")))
}

/// The chunk policies: registered name, shipped model, guidance on.
pub const CHUNK_POLICIES: [(&str, &str, bool); 5] = [
    ("ultradp", "ultradp", true),
    ("ultradp-noguide", "ultradp", false),
    ("ultradp-no-wrench", "ultradp_no_wrench", true),
    ("ultradp-no-pose", "ultradp_no_pose", true),
    ("bc", "bc", false),
];

fn chunk_names() -> String {
    CHUNK_POLICIES.map(|(n, _, _)| n).join(", ")
}

/// A shipped chunk model, loaded once per process and shared by every episode.
pub fn shipped_chunk_model(model: &str) -> Result<Arc<ChunkModel>> {
    static SHIPPED: Mutex<BTreeMap<String, Arc<ChunkModel>>> = Mutex::new(BTreeMap::new());
    let mut loaded = SHIPPED.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(m) = loaded.get(model) {
        return Ok(m.clone());
    }
    let m = Arc::new(ChunkModel::shipped(model)?);
    loaded.insert(model.to_string(), m.clone());
    Ok(m)
}

/// Width of the carotid scans' image (m): the shipped linear probe's aperture.
pub fn carotid_image_width_m() -> Result<f64> {
    let path = sono_sim::assets::probe(LINEAR_PROBE);
    match ProbeSpec::load(&path)?.face {
        ProbeFace::Linear { aperture_m, .. } => Ok(aperture_m),
        ProbeFace::Curvilinear { .. } => bail!("{}: not a linear probe", path.display()),
    }
}

/// The simplest decision maker: keeps the probe where the hand-over left it, pressing as it was. The
/// floor every learned policy is compared against (it scans nothing), and the door's own check.
#[derive(Debug, Default, Clone)]
pub struct HoldContact {
    pressing_force_n: f64,
}

impl Policy for HoldContact {
    fn name(&self) -> &str {
        "hold"
    }

    fn reset(&mut self, context: &EpisodeContext) {
        self.pressing_force_n = context.pressing_force_n;
    }

    fn act(&mut self, _observation: &Observation) -> Decision {
        Decision::one(Action::hold(self.pressing_force_n))
    }
}
