//! The topics of an episode and their schemas. Foxglove's well-known schemas in JSON encoding (times as
//! `{sec, nsec}`), ROS 2 messages in CDR (the images among them, whose bytes JSON would carry as
//! base64), and this project's own JSON schemas for what has no well-known type. The JSON schemas are written from Foxglove's message reference
//! (docs.foxglove.dev/docs/sdk/schemas); Foxglove recognises them by name.

use crate::cdr::{
    COMPRESSED_IMAGE_SCHEMA, IMAGE_SCHEMA, JOINT_STATE_SCHEMA, WRENCH_STAMPED_SCHEMA,
};

/// A topic's name, its schema and the encodings.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TopicSpec {
    pub topic: &'static str,
    pub schema_name: &'static str,
    /// `jsonschema` or `ros2msg`.
    pub schema_encoding: &'static str,
    pub schema: &'static str,
    /// `json` or `cdr`.
    pub message_encoding: &'static str,
}

macro_rules! time_schema {
    () => {
        r#"{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}},"required":["sec","nsec"]}"#
    };
}
macro_rules! vector3_schema {
    () => {
        r#"{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}},"required":["x","y","z"]}"#
    };
}
macro_rules! quaternion_schema {
    () => {
        r#"{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}},"required":["x","y","z","w"]}"#
    };
}

macro_rules! schema {
    ($($part:expr),* $(,)?) => { concat!($($part),*) };
}

/// `foxglove.PoseInFrame`.
pub const POSE_IN_FRAME_SCHEMA: &str = schema!(
    r#"{"title":"foxglove.PoseInFrame","description":"A timestamped pose in a named frame","type":"object","properties":{"#,
    r#""timestamp":{"title":"time","type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}}},"#,
    r#""frame_id":{"type":"string"},"pose":{"title":"foxglove.Pose","type":"object","properties":{"#,
    r#""position":{"title":"foxglove.Vector3","type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}},"#,
    r#""orientation":{"title":"foxglove.Quaternion","type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}}}}}"#
);

/// `foxglove.FrameTransforms`.
pub const FRAME_TRANSFORMS_SCHEMA: &str = schema!(
    r#"{"title":"foxglove.FrameTransforms","description":"An array of FrameTransform messages","type":"object","properties":{"transforms":{"type":"array","items":{"#,
    r#""title":"foxglove.FrameTransform","type":"object","properties":{"#,
    r#""timestamp":{"title":"time","type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}}},"#,
    r#""parent_frame_id":{"type":"string"},"child_frame_id":{"type":"string"},"#,
    r#""translation":{"title":"foxglove.Vector3","type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}},"#,
    r#""rotation":{"title":"foxglove.Quaternion","type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}}}}}}"#
);

/// `foxglove.Log` (safety events and operator marks).
pub const LOG_SCHEMA: &str = schema!(
    r#"{"title":"foxglove.Log","description":"A log message","type":"object","properties":{"#,
    r#""timestamp":{"title":"time","type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}}},"#,
    r#""level":{"title":"foxglove.LogLevel","description":"0 UNKNOWN, 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL","oneOf":["#,
    r#"{"title":"UNKNOWN","const":0},{"title":"DEBUG","const":1},{"title":"INFO","const":2},{"title":"WARNING","const":3},{"title":"ERROR","const":4},{"title":"FATAL","const":5}]},"#,
    r#""message":{"type":"string"},"name":{"type":"string"},"file":{"type":"string"},"line":{"type":"integer","minimum":0}}}"#
);

/// `sonodojo.Action`: the decision of the demonstrator or policy.
pub const ACTION_SCHEMA: &str = schema!(
    r#"{"title":"sonodojo.Action","description":"Probe-frame pose increment (probe_from_next_probe) and desired contact wrench (probe frame, patient on probe), SI units","type":"object","properties":{"#,
    r#""timestamp":"#,
    time_schema!(),
    r#","translation_m":"#,
    vector3_schema!(),
    r#","rotation":"#,
    quaternion_schema!(),
    r#","force_n":"#,
    vector3_schema!(),
    r#","torque_nm":"#,
    vector3_schema!(),
    r#"},"required":["timestamp","translation_m","rotation","force_n","torque_nm"]}"#
);

/// `sonodojo.OperatorInput`: what the operator (or scripted sonographer) does at the probe: the hand
/// wrench in assist mode or the twist in teleop mode, and the force target; replay re-drives the sim
/// with these.
pub const OPERATOR_INPUT_SCHEMA: &str = schema!(
    r#"{"title":"sonodojo.OperatorInput","type":"object","properties":{"#,
    r#""timestamp":"#,
    time_schema!(),
    r#","hand_force_world_n":"#,
    vector3_schema!(),
    r#","hand_torque_world_nm":"#,
    vector3_schema!(),
    r#","twist_linear_probe_m_per_s":"#,
    vector3_schema!(),
    r#","twist_angular_probe_rad_per_s":"#,
    vector3_schema!(),
    r#","force_target_n":{"type":"number"},"clutch":{"type":"boolean"}},"#,
    r#""required":["timestamp","hand_force_world_n","hand_torque_world_nm","twist_linear_probe_m_per_s","twist_angular_probe_rad_per_s","force_target_n","clutch"]}"#
);

/// `sonodojo.ControllerMode`.
pub const CONTROLLER_MODE_SCHEMA: &str = schema!(
    r#"{"title":"sonodojo.ControllerMode","type":"object","properties":{"#,
    r#""timestamp":"#,
    time_schema!(),
    r#","controller":{"type":"string","enum":["force_impedance","force_position"]},"#,
    r#""mode":{"type":"string","enum":["autonomous","assist","teleop"]},"force_target_n":{"type":"number"}},"#,
    r#""required":["timestamp","controller","mode","force_target_n"]}"#
);

/// `sonodojo.FrameTruth`: the ground truth of an ultrasound frame (see `sono_imaging::bmode::FrameTruth`).
pub const FRAME_TRUTH_SCHEMA: &str = schema!(
    r#"{"title":"sonodojo.FrameTruth","type":"object","properties":{"timestamp":"#,
    time_schema!(),
    r#","truth":{"type":"object"}},"required":["timestamp","truth"]}"#
);

/// `sonodojo.ContactEstimate`: the contact point and the skin's inward normal at it, as the robot
/// estimates them from the compensated wrench (`sono_control::normal`), or `null` when there is none.
pub const CONTACT_ESTIMATE_SCHEMA: &str = schema!(
    r#"{"title":"sonodojo.ContactEstimate","description":"Contact point (m) and the skin's inward normal (unit) estimated from the compensated wrench, probe frame; null when there is no estimate (normal alignment off, too little force, no solution on the face)","type":"object","properties":{"#,
    r#""timestamp":"#,
    time_schema!(),
    r#","contact":{"oneOf":[{"type":"null"},{"type":"object","properties":{"point_m":"#,
    vector3_schema!(),
    r#","normal":"#,
    vector3_schema!(),
    r#"},"required":["point_m","normal"]}]}},"required":["timestamp","contact"]}"#
);

/// `sonodojo.Breathing`: breathing detection under the probe (`sono_control::breathing`).
pub const BREATHING_SCHEMA: &str = schema!(
    r#"{"title":"sonodojo.Breathing","description":"Breathing detected under the probe: true during inspiration, false otherwise; null when detection does not run or has not decided yet","type":"object","properties":{"#,
    r#""timestamp":"#,
    time_schema!(),
    r#","inspiration":{"type":["boolean","null"]}},"required":["timestamp","inspiration"]}"#
);

/// The frame as PNG (lossless): bytes in CDR, where JSON would need base64 (a third more).
pub const ULTRASOUND: TopicSpec = cdr_topic(
    "/ultrasound/image",
    "sensor_msgs/msg/CompressedImage",
    COMPRESSED_IMAGE_SCHEMA,
);
pub const ULTRASOUND_TRUTH: TopicSpec = json_topic(
    "/ultrasound/truth",
    "sonodojo.FrameTruth",
    FRAME_TRUTH_SCHEMA,
);
pub const WRIST_COLOUR: TopicSpec = cdr_topic(
    "/wrist/color",
    "sensor_msgs/msg/CompressedImage",
    COMPRESSED_IMAGE_SCHEMA,
);
/// Depth as 16UC1 whole millimetres (0 invalid), raw: zstd compresses it (`messages::depth_mm`).
pub const WRIST_DEPTH: TopicSpec = cdr_topic("/wrist/depth", "sensor_msgs/msg/Image", IMAGE_SCHEMA);
pub const PROBE_POSE: TopicSpec =
    json_topic("/probe/pose", "foxglove.PoseInFrame", POSE_IN_FRAME_SCHEMA);
/// The probe pose from the arm's own kinematics at the sensed joint positions: what a policy is given
/// (the `/probe/pose` above is the simulation's, which replay compares with).
pub const PROBE_POSE_KINEMATIC: TopicSpec = json_topic(
    "/probe/pose_kinematic",
    "foxglove.PoseInFrame",
    POSE_IN_FRAME_SCHEMA,
);
pub const TF: TopicSpec = json_topic("/tf", "foxglove.FrameTransforms", FRAME_TRANSFORMS_SCHEMA);
pub const WRENCH: TopicSpec = cdr_topic(
    "/probe/wrench",
    "geometry_msgs/msg/WrenchStamped",
    WRENCH_STAMPED_SCHEMA,
);
/// The raw F/T reading: sensor frame, about the sensor origin, payload, bias and noise included.
pub const FT_RAW: TopicSpec = cdr_topic(
    "/ft_sensor/raw",
    "geometry_msgs/msg/WrenchStamped",
    WRENCH_STAMPED_SCHEMA,
);
pub const CONTACT: TopicSpec = json_topic(
    "/probe/contact",
    "sonodojo.ContactEstimate",
    CONTACT_ESTIMATE_SCHEMA,
);
pub const BREATHING: TopicSpec =
    json_topic("/probe/breathing", "sonodojo.Breathing", BREATHING_SCHEMA);
pub const JOINTS: TopicSpec = cdr_topic(
    "/joint_states",
    "sensor_msgs/msg/JointState",
    JOINT_STATE_SCHEMA,
);
pub const ACTION: TopicSpec = json_topic("/action", "sonodojo.Action", ACTION_SCHEMA);
pub const OPERATOR: TopicSpec = json_topic(
    "/operator/input",
    "sonodojo.OperatorInput",
    OPERATOR_INPUT_SCHEMA,
);
pub const MODE: TopicSpec = json_topic(
    "/controller/mode",
    "sonodojo.ControllerMode",
    CONTROLLER_MODE_SCHEMA,
);
pub const SAFETY: TopicSpec = json_topic("/safety", "foxglove.Log", LOG_SCHEMA);
pub const MARKS: TopicSpec = json_topic("/marks", "foxglove.Log", LOG_SCHEMA);

const fn json_topic(topic: &'static str, name: &'static str, schema: &'static str) -> TopicSpec {
    TopicSpec {
        topic,
        schema_name: name,
        schema_encoding: "jsonschema",
        schema,
        message_encoding: "json",
    }
}

/// A ROS 2 message in CDR, its schema in the ros2msg text form.
const fn cdr_topic(topic: &'static str, name: &'static str, schema: &'static str) -> TopicSpec {
    TopicSpec {
        topic,
        schema_name: name,
        schema_encoding: "ros2msg",
        schema,
        message_encoding: "cdr",
    }
}

/// Every topic, in channel order (the observation channels added later come last, so the older
/// topics keep their channel ids).
pub const TOPICS: [TopicSpec; 17] = [
    ULTRASOUND,
    ULTRASOUND_TRUTH,
    WRIST_COLOUR,
    WRIST_DEPTH,
    PROBE_POSE,
    TF,
    WRENCH,
    JOINTS,
    ACTION,
    OPERATOR,
    MODE,
    SAFETY,
    MARKS,
    PROBE_POSE_KINEMATIC,
    FT_RAW,
    CONTACT,
    BREATHING,
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_json_schema_parses() {
        for t in TOPICS.iter().filter(|t| t.schema_encoding == "jsonschema") {
            let v: serde_json::Value =
                serde_json::from_str(t.schema).unwrap_or_else(|e| panic!("{}: {e}", t.schema_name));
            assert_eq!(v["title"], t.schema_name, "{}", t.topic);
        }
    }
}
