//! # sono_record
//!
//! Episodes as MCAP files that Foxglove opens: ultrasound and wrist colour as PNG in ROS 2
//! `CompressedImage`s and wrist depth as an `Image` (CDR, [`png_codec`]), probe pose (the simulation's and the kinematic one) and kinematic tree as `foxglove.PoseInFrame` /
//! `FrameTransforms`, contact wrench, raw F/T reading and joint states as ROS 2 messages in CDR, the
//! contact and breathing estimates, the operator's input, the action, the controller mode, safety
//! events and marks ([`schema`], [`messages`]). Episode metadata goes in MCAP metadata records.
//!
//! [`writer::EpisodeRecorder`] writes on its own thread (the 1 kHz loop only sends), in zstd chunks
//! closed at least once a second of simulated time, so a killed recorder, or one whose disk filled,
//! leaves a file readable up to its last closed chunk; it closes the episode properly before the file
//! outgrows its size ceiling. [`stream::McapStream`] is the one reader: it streams a file and verifies
//! every chunk (CRC, lengths, claimed times, message indexes) before handing out anything from it, and
//! says whether the file was complete, cut short or corrupt, and where. [`reader::Episode`] decodes
//! what it reads; it refuses a corrupt file, in one line naming the file and its first corrupt chunk,
//! so replay (headless and in the app) and the training loader refuse it too rather than use part of
//! a file whose metadata may be damaged. [`recover::recover`] rewrites what checked out (the chunks
//! before the first corrupt one) as a valid, indexed file, which replays. [`limits`] bounds what is written and read. [`loader`] yields training windows
//! of observations (`sono_decide::Observation`, as a live policy gets them) and actions from a folder
//! of episodes.
//! [`session::RecordingSession`] is an operator's run of episodes (start, stop, discard, mark), and
//! [`plugin::RecordPlugin`] records from the app's pipeline.

mod budget;
pub mod cdr;
pub mod error;
pub mod limits;
pub mod loader;
pub mod messages;
pub mod plugin;
pub mod png_codec;
pub mod reader;
mod recorder;
pub mod recover;
pub mod schema;
pub mod session;
pub mod sink;
pub mod status;
pub mod stream;
mod verify;
pub mod writer;

pub mod prelude {
    pub use crate::error::RecordError;
    pub use crate::messages::{Image, OperatorInput, Pixels, Sample, TimeNs, ns_from_s};
    pub use crate::reader::Episode;
    pub use crate::recover::recover;
    pub use crate::stream::ReadStatus;
    pub use crate::writer::{
        EpisodeMeta, EpisodeRecorder, EpisodeResult, RecorderConfig, RecorderStatus, StopReason,
    };
}
