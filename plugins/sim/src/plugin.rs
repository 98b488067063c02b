//! The Bevy side of the simulation: the fixed-rate pipeline every feature slots into, and the systems
//! that move data between the ECS and [`SimWorld`](crate::world::SimWorld).

use bevy::app::{App, FixedUpdate, Plugin};
use bevy::ecs::prelude::*;
use bevy::ecs::schedule::{LogLevel, ScheduleBuildSettings, SingleThreadedExecutor};
use bevy::time::{Fixed, Time};

use nalgebra::Isometry3;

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

/// The simulation crate's own systems, for the other crates to order against (never by function name).
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SimCore {
    /// `Sense`: the sensor values of the current state ([`Sensors`]); everything else in `Sense` after.
    PublishSensors,
    /// `Actuate`: the torque command to the robot, after anything else that acts in `Actuate`.
    SendTorque,
    /// `Step`: the physics step; what renders the new state runs after it.
    Physics,
}

/// Makes any two systems of the fixed pipeline that touch the same data without an order between them
/// an error when the schedule is built (as avian's tests do): their order would be up to Bevy, and a
/// run would no longer be a function of its seed. The session library turns it on in debug builds, so
/// every test checks every pipeline it assembles.
pub fn deny_ambiguities(app: &mut App) {
    app.edit_schedule(FixedUpdate, |schedule| {
        schedule.set_build_settings(ScheduleBuildSettings {
            ambiguity_detection: LogLevel::Error,
            ..ScheduleBuildSettings::default()
        });
    });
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
    /// The probe pose from the arm's kinematics at `q_rad` (world frame), set later in `Sense` by the
    /// controllers' estimation (identity before it runs).
    pub world_from_probe: Isometry3<f64>,
    /// The compensated contact wrench (probe frame, patient on probe, about the face centre), set later
    /// in `Sense` once the F/T payload is calibrated.
    pub contact_wrench_probe: Option<Wrench>,
}

/// The gravity-free joint torque for this step (N m), written in `Control`, possibly changed in `Safety`,
/// sent in `Actuate`.
#[derive(Resource, Debug, Clone, Default)]
pub struct JointTorqueCommand(pub JointVector);

/// Runs the simulation in Bevy's fixed schedule at `rate_hz` (1 kHz, the Franka control rate).
///
/// The app inserts a [`Sim`] resource before `App::finish` ([`require`] checks it there).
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
            .configure_sets(
                FixedUpdate,
                SimCore::PublishSensors.in_set(SimSystems::Sense),
            )
            .configure_sets(FixedUpdate, SimCore::SendTorque.in_set(SimSystems::Actuate))
            .configure_sets(FixedUpdate, SimCore::Physics.in_set(SimSystems::Step))
            .add_systems(FixedUpdate, publish_sensors.in_set(SimCore::PublishSensors))
            .add_systems(FixedUpdate, send_torque_command.in_set(SimCore::SendTorque))
            .add_systems(FixedUpdate, step_world.in_set(SimCore::Physics));
        // One step is one thread: the pipeline is a chain, and a run must not depend on scheduling.
        app.edit_schedule(FixedUpdate, |schedule| {
            schedule.set_executor(SingleThreadedExecutor::new());
        });
    }

    fn finish(&self, app: &mut App) {
        require::<Sim>(app, "SimPlugin");
    }
}

/// A plugin's required resource must be in place when the app is finished: a missing one is a mistake
/// in assembling the app, reported there with what to insert, never a pipeline that silently does
/// nothing.
///
/// # Panics
/// When `R` is missing (a programming error, not bad input).
pub fn require<R: Resource>(app: &App, plugin: &str) {
    assert!(
        app.world().contains_resource::<R>(),
        "{plugin} needs the resource {} before App::finish: insert it when assembling the app",
        std::any::type_name::<R>()
    );
}

/// `Sense`: copy the robot's sensor values out of the world.
pub fn publish_sensors(sim: Res<Sim>, mut sensors: ResMut<Sensors>) {
    let s = sim.0.state();
    *sensors = Sensors {
        time_s: s.time_s,
        q_rad: s.q_rad,
        qd_rad_per_s: s.qd_rad_per_s,
        ft_raw_sensor: s.ft_raw_sensor,
        external_wrench_probe: s.external_wrench_probe,
        world_from_probe: Isometry3::identity(),
        contact_wrench_probe: None,
    };
}

/// `Actuate`: hand this step's torque to the robot.
pub fn send_torque_command(mut sim: ResMut<Sim>, command: Res<JointTorqueCommand>) {
    sim.0.command_torque(&command.0);
}

/// `Step`: advance the world.
pub fn step_world(mut sim: ResMut<Sim>) {
    sim.0.step();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Resource, Default)]
    struct Count(u32);

    fn add_one(mut c: ResMut<Count>) {
        c.0 += 1;
    }

    fn double(mut c: ResMut<Count>) {
        c.0 *= 2;
    }

    fn pipeline(ordered: bool) -> App {
        let mut app = App::new();
        app.init_resource::<Count>();
        deny_ambiguities(&mut app);
        if ordered {
            app.add_systems(
                FixedUpdate,
                (add_one, double).chain().in_set(SimSystems::Record),
            );
        } else {
            app.add_systems(FixedUpdate, (add_one, double).in_set(SimSystems::Record));
        }
        app
    }

    #[test]
    fn ordered_writers_of_one_resource_build() {
        let mut app = pipeline(true);
        app.world_mut().run_schedule(FixedUpdate);
        assert_eq!(app.world().resource::<Count>().0, 2);
    }

    #[test]
    #[should_panic(expected = "mbigu")]
    fn two_unordered_writers_of_one_resource_are_an_error() {
        pipeline(false).world_mut().run_schedule(FixedUpdate);
    }
}
