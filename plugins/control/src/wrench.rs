//! From a raw F/T reading to the contact wrench a controller uses: bias and payload removed with the
//! calibrated [`PayloadEstimate`], moved to the probe face and its frame.

use sono_sim::ft_sensor::{PayloadEstimate, Wrench};
use sono_sim::robot::model::JointVector;

use crate::kinematics::ArmKinematics;

/// Patient-on-probe wrench in the probe frame, about the face centre.
pub fn contact_wrench_probe(
    kin: &ArmKinematics,
    payload: &PayloadEstimate,
    q_rad: &JointVector,
    raw_sensor: &Wrench,
) -> Wrench {
    let g_sensor = kin.gravity_in_sensor(q_rad);
    let contact_sensor = payload.compensate(raw_sensor, &g_sensor);
    let sensor_from_probe = kin.probe_in_sensor();
    contact_sensor
        .about(&sensor_from_probe.translation.vector)
        .rotated(&sensor_from_probe.rotation.inverse())
}

/// Pressing force along the probe's z (N): positive when the probe pushes into the tissue.
pub fn pressing_force_n(contact_probe: &Wrench) -> f64 {
    -contact_probe.force_n.z
}
