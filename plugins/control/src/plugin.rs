//! Bevy wrapping of the controllers: contact estimation in `Sense`, the scripted routine in `Decide`,
//! the controllers in `Control`. The cores never see the ECS.

use bevy::app::{App, FixedUpdate, Plugin};
use bevy::ecs::prelude::*;
use sono_sim::ft_sensor::{PayloadEstimate, Wrench};
use sono_sim::plugin::{JointTorqueCommand, Sensors, SimSystems, publish_sensors};

use crate::impedance::ImpedanceController;
use crate::joint::{JointImpedanceGains, joint_impedance};
use crate::kinematics::ArmKinematics;
use crate::routine::{ContactRoutine, ControlCommand};
use crate::wrench::contact_wrench_probe;

/// The controllers and what they know about the arm.
#[derive(Resource, Debug)]
pub struct Controllers {
    pub kin: ArmKinematics,
    pub impedance: ImpedanceController,
    pub joint_gains: JointImpedanceGains,
    pub dt_s: f64,
}

/// The calibrated payload, once known.
#[derive(Resource, Debug, Default)]
pub struct PayloadCompensation(pub Option<PayloadEstimate>);

/// The compensated contact wrench (probe frame, about the face centre), once calibrated.
#[derive(Resource, Debug, Default)]
pub struct ContactEstimate(pub Option<Wrench>);

/// The scripted routine deciding targets, its latest command, and its failure if it failed.
#[derive(Resource, Debug)]
pub struct ActiveRoutine {
    pub routine: ContactRoutine,
    pub command: Option<ControlCommand>,
    pub error: Option<String>,
}

/// Adds contact estimation, the routine and the controllers to the fixed pipeline. The app inserts
/// [`Controllers`] (and [`ActiveRoutine`] for a scripted scan).
#[derive(Debug, Default, Clone)]
pub struct ControlPlugin;

impl Plugin for ControlPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<PayloadCompensation>()
            .init_resource::<ContactEstimate>()
            .add_systems(
                FixedUpdate,
                estimate_contact
                    .in_set(SimSystems::Sense)
                    .after(publish_sensors),
            )
            .add_systems(FixedUpdate, run_routine.in_set(SimSystems::Decide))
            .add_systems(FixedUpdate, run_controllers.in_set(SimSystems::Control));
    }
}

/// `Sense`: compensated contact wrench from the raw reading.
pub fn estimate_contact(
    controllers: Option<Res<Controllers>>,
    payload: Res<PayloadCompensation>,
    sensors: Res<Sensors>,
    mut estimate: ResMut<ContactEstimate>,
) {
    let (Some(c), Some(p)) = (controllers, payload.0.as_ref()) else {
        return;
    };
    estimate.0 = Some(contact_wrench_probe(
        &c.kin,
        p,
        &sensors.q_rad,
        &sensors.ft_raw_sensor,
    ));
}

/// `Decide`: advance the scripted routine.
pub fn run_routine(
    controllers: Option<Res<Controllers>>,
    routine: Option<ResMut<ActiveRoutine>>,
    sensors: Res<Sensors>,
    estimate: Res<ContactEstimate>,
    mut payload: ResMut<PayloadCompensation>,
) {
    let (Some(c), Some(mut r)) = (controllers, routine) else {
        return;
    };
    if r.error.is_some() {
        return;
    }
    let result = r.routine.update(
        &c.kin,
        c.dt_s,
        &sensors.q_rad,
        &sensors.ft_raw_sensor,
        estimate.0.as_ref(),
    );
    match result {
        Ok(cmd) => r.command = Some(cmd),
        Err(e) => r.error = Some(e.to_string()),
    }
    if payload.0.is_none() {
        payload.0 = r.routine.payload().copied();
    }
}

/// `Control`: joint torques from the current command. Without a command, hold still (zero torque:
/// the robot compensates gravity).
pub fn run_controllers(
    controllers: Option<ResMut<Controllers>>,
    routine: Option<Res<ActiveRoutine>>,
    sensors: Res<Sensors>,
    estimate: Res<ContactEstimate>,
    mut torque: ResMut<JointTorqueCommand>,
) {
    let Some(mut c) = controllers else { return };
    let command = routine.and_then(|r| r.command);
    let c = &mut *c;
    torque.0 = match command {
        Some(ControlCommand::Joint(q_target)) => {
            c.impedance.reset();
            joint_impedance(
                &c.joint_gains,
                &sensors.q_rad,
                &sensors.qd_rad_per_s,
                &q_target,
            )
        }
        Some(ControlCommand::Cartesian(target)) => c.impedance.torque(
            &c.kin,
            &sensors.q_rad,
            &sensors.qd_rad_per_s,
            &estimate.0.unwrap_or_default(),
            &target,
            c.dt_s,
        ),
        None => Default::default(),
    };
}
