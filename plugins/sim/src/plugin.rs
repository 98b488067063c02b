//! The Bevy side of the simulation: the fixed-rate pipeline every feature slots into, and the systems
//! that move data between the ECS and [`SimWorld`](crate::world::SimWorld).

use bevy::app::{App, FixedUpdate, Plugin};
use bevy::ecs::prelude::*;
use bevy::time::{Fixed, Time};

use crate::ft_sensor::Wrench;
use crate::robot::model::JointVector;
use crate::world::SimWorld;

/// The phases of one fixed step, in order. Chained once, here, in [`SimPlugin`]:
///
/// 1. `Sense`: sensor values of the current state are published ([`Sensors`]).
/// 2. `Decide`: a decision maker (policy, teleop, scripted sonographer) may emit an upper-level target
///    (about every 100 ms; it runs every step and decides itself when to act).
/// 3. `Control`: the active controller turns targets and sensors into a [`JointTorqueCommand`].
/// 4. `Safety`: the supervisor may clamp, hold or stop that command.
/// 5. `Actuate`: the command goes to the robot's torque interface.
/// 6. `Step`: physics, breathing and contact advance by one `dt_s`.
/// 7. `Record`: recorders and metrics read the new state.
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SimSystems {
    Sense,
    Decide,
    Control,
    Safety,
    Actuate,
    Step,
    Record,
}

/// The simulation, as a resource.
#[derive(Resource, Debug)]
pub struct Sim(pub SimWorld);

/// What the robot's own sensors report at the start of a step: what a controller may use.
#[derive(Resource, Debug, Clone, Default)]
pub struct Sensors {
    pub time_s: f64,
    pub q_rad: JointVector,
    pub qd_rad_per_s: JointVector,
    /// Raw F/T reading (sensor frame, about the sensor origin, with payload, bias, noise).
    pub ft_raw_sensor: Wrench,
    /// The arm's joint-torque estimate of the external wrench (probe frame, about the face centre).
    pub external_wrench_probe: Wrench,
}

/// The gravity-free joint torque for this step (N m), written in `Control`, possibly changed in `Safety`,
/// sent in `Actuate`.
#[derive(Resource, Debug, Clone, Default)]
pub struct JointTorqueCommand(pub JointVector);

/// Runs the simulation in Bevy's fixed schedule at `rate_hz` (1 kHz, the Franka control rate).
///
/// The app inserts a [`Sim`] resource before it first updates; without one these systems do nothing.
#[derive(Debug, Clone)]
pub struct SimPlugin {
    pub rate_hz: f64,
}

impl Default for SimPlugin {
    fn default() -> Self {
        Self { rate_hz: 1000.0 }
    }
}

impl Plugin for SimPlugin {
    fn build(&self, app: &mut App) {
        app.insert_resource(Time::<Fixed>::from_hz(self.rate_hz))
            .init_resource::<Sensors>()
            .init_resource::<JointTorqueCommand>()
            .configure_sets(
                FixedUpdate,
                (
                    SimSystems::Sense,
                    SimSystems::Decide,
                    SimSystems::Control,
                    SimSystems::Safety,
                    SimSystems::Actuate,
                    SimSystems::Step,
                    SimSystems::Record,
                )
                    .chain(),
            )
            .add_systems(FixedUpdate, publish_sensors.in_set(SimSystems::Sense))
            .add_systems(FixedUpdate, send_torque_command.in_set(SimSystems::Actuate))
            .add_systems(FixedUpdate, step_world.in_set(SimSystems::Step));
    }
}

/// `Sense`: copy the robot's sensor values out of the world.
pub fn publish_sensors(sim: Option<Res<Sim>>, mut sensors: ResMut<Sensors>) {
    let Some(sim) = sim else { return };
    let s = sim.0.state();
    *sensors = Sensors {
        time_s: s.time_s,
        q_rad: s.q_rad,
        qd_rad_per_s: s.qd_rad_per_s,
        ft_raw_sensor: s.ft_raw_sensor,
        external_wrench_probe: s.external_wrench_probe,
    };
}

/// `Actuate`: hand this step's torque to the robot.
pub fn send_torque_command(sim: Option<ResMut<Sim>>, command: Res<JointTorqueCommand>) {
    if let Some(mut sim) = sim {
        sim.0.command_torque(&command.0);
    }
}

/// `Step`: advance the world.
pub fn step_world(sim: Option<ResMut<Sim>>) {
    if let Some(mut sim) = sim {
        sim.0.step();
    }
}
