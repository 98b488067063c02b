//! # sono_record
//!
//! Episodes as MCAP files that Foxglove opens: ultrasound, wrist colour and depth as `foxglove.RawImage`,
//! probe pose and kinematic tree as `foxglove.PoseInFrame` / `FrameTransforms`, contact wrench and joint
//! states as ROS 2 messages in CDR, the operator's input, the action, the controller mode, safety events
//! and marks ([`schema`], [`messages`]). Episode metadata goes in MCAP metadata records.
//!
//! [`writer::EpisodeRecorder`] writes on its own thread (the 1 kHz loop only sends), in zstd chunks
//! closed at least once a second of simulated time, so a killed recorder leaves a file readable up to its
//! last closed chunk; [`reader::Episode`] reads such files, and [`recover::recover`] rewrites them with
//! their index. [`loader`] yields training windows of observations and actions from a folder of episodes.
//! [`session::RecordingSession`] is an operator's run of episodes (start, stop, discard, mark), and
//! [`plugin::RecordPlugin`] records from the app's pipeline.

pub mod cdr;
pub mod error;
pub mod loader;
pub mod messages;
pub mod plugin;
pub mod reader;
pub mod recover;
pub mod schema;
pub mod session;
pub mod writer;

pub mod prelude {
    pub use crate::error::RecordError;
    pub use crate::messages::{Image, OperatorInput, Pixels, Sample, TimeNs, ns_from_s};
    pub use crate::reader::Episode;
    pub use crate::recover::recover;
    pub use crate::writer::{EpisodeMeta, EpisodeRecorder, EpisodeResult, RecorderConfig};
}
