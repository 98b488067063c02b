//! The headless runner: the same plugins as the app on `MinimalPlugins`, stepped by hand.

pub mod collect;
pub mod image;
pub mod live;
pub mod metrics;
pub mod scan;
pub mod scenario;
pub mod teleop;
