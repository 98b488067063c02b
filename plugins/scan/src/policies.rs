//! The decision makers a session can be given by name: the one place a new [`Policy`] is registered.
//!
//! [`PolicyRegistry::builtin`] lists what ships; a caller (a test, an evaluation, a user's own crate)
//! adds its own with [`PolicyRegistry::register`] and runs them through the same door.

use std::collections::BTreeMap;

use anyhow::{Result, bail};
use sono_decide::{Action, Decision, EpisodeContext, Observation, Policy, Task};

/// Makes a fresh policy for an episode of a task.
pub type PolicyFactory = Box<dyn Fn(Task) -> Box<dyn Policy> + Send + Sync>;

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
        r
    }

    /// Adds (or replaces) `name`.
    pub fn register(
        &mut self,
        name: &str,
        factory: impl Fn(Task) -> Box<dyn Policy> + Send + Sync + 'static,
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
            Some(f) => Ok(f(task)),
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
