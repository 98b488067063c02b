//! The decision makers a session can be given by name: the one place a new [`Policy`] is registered.
//!
//! [`PolicyRegistry::builtin`] lists what ships; a caller (a test, an evaluation, a user's own crate)
//! adds its own with [`PolicyRegistry::register`] and runs them through the same door.
//!
//! Shipped:
//! - `hold`: keeps the hand-over's pose and force (the floor of every comparison);
//! - `vs`: visual servoing on the shipped landmark encoder's detection (carotid;
//!   `sono_policies::servo`).

use std::collections::BTreeMap;
use std::sync::{Arc, OnceLock};

use anyhow::{Context, Result, anyhow, bail};
use sono_decide::{Action, Decision, EpisodeContext, Observation, Policy, Task};
use sono_imaging::views::LINEAR_PROBE;
use sono_policies::encoder::Detector;
use sono_policies::servo::{ServoConfig, VisualServo};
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

    /// A fresh `name` for `task`, or an error listing the known names.
    pub fn make(&self, name: &str, task: Task) -> Result<Box<dyn Policy>> {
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
