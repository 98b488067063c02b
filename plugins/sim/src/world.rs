//! [`SimWorld`]: the whole simulation as plain Rust with explicit state. One call to [`SimWorld::step`]
//! advances the arm (a Rapier multibody in reduced coordinates), the breathing patient and the soft
//! contact by `dt_s`, and produces the sensor readings of the new state. Bevy is not involved here.

use nalgebra::{Isometry3, Point3, Vector3};
use rapier3d::prelude::{
    ColliderBuilder, ColliderHandle, GenericJoint, GenericJointBuilder, IntegrationParameters,
    JointAxesMask, JointAxis, MassProperties, MultibodyJointHandle, PhysicsWorld, QueryFilter, Ray,
    RigidBodyBuilder, RigidBodyHandle, Vector,
};
use serde::{Deserialize, Serialize};

use crate::contact::{ContactConfig, ContactField, ProbeTwist, compute_contact};
use crate::convert::{pose_from_rapier, pose_to_rapier, vec_from_rapier, vec_to_rapier};
use crate::error::SimError;
use crate::ft_sensor::{
    ExternalWrenchObserver, FtFault, FtSensor, FtSensorConfig, PayloadMotion, Wrench, ideal_reading,
};
use crate::patient::body::{PatientBody, region_collider};
use crate::probe::{FaceElement, ProbeSpec};
use crate::robot::actuation::{ActuationFlags, GazFriction, TorqueInterface};
use crate::robot::config::LoadedRobot;
use crate::robot::model::{
    GRAVITY_M_PER_S2, JointVector, LinkInertia, NDOF, RobotModel, ToolFrame,
};
use crate::subject::Subject;
use crate::validate::{Checker, Validate};

/// Half extents of the bed (m) and its centre along the body axis; its top is z = 0. A 2.2 m
/// examination bed (the length of a hospital bed with its extension) under the patient from head to
/// feet: the tallest generated subject (2.0 m) lies on it whole.
pub const BED_HALF_EXTENTS_M: (f64, f64, f64) = (1.1, 0.45, 0.3);
pub const BED_CENTRE_X_M: f64 = -0.05;

/// What a ray met.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RayHit {
    pub distance_m: f64,
    pub normal: Vector3<f64>,
    pub is_bed: bool,
}

/// Name of the probe-face frame added to the robot model when the probe is mounted.
pub const PROBE_FRAME: &str = "probe";

/// Where things stand and how the world steps.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    pub dt_s: f64,
    /// Robot base position in the world (bed) frame (m); the base is rotated by `base_yaw_rad` about z.
    pub base_position_m: [f64; 3],
    pub base_yaw_rad: f64,
    pub ft_sensor: FtSensorConfig,
    pub contact: ContactConfig,
    /// A sensor fault to inject (fault scenarios and tests); none by default.
    pub ft_fault: Option<FtFault>,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            dt_s: 1e-3,
            // Beside the bed on the patient's right (+y), level with the shoulders, facing the bed.
            base_position_m: [0.45, 0.55, 0.0],
            base_yaw_rad: -std::f64::consts::FRAC_PI_2,
            ft_sensor: FtSensorConfig::default(),
            contact: ContactConfig::default(),
            ft_fault: None,
        }
    }
}

impl SimConfig {
    pub fn world_from_base(&self) -> Isometry3<f64> {
        Isometry3::new(
            Vector3::from(self.base_position_m),
            Vector3::z() * self.base_yaw_rad,
        )
    }
}

impl Validate for SimConfig {
    fn check(&self, c: &mut Checker) {
        // The Franka control loop runs at 1 kHz; the contact model is stable to 2 ms, and a step under
        // 0.2 ms only multiplies the run time (a run's step count is bounded by it).
        c.range("dt_s", self.dt_s, 2e-4, 2e-3, "physics step");
        c.each(
            "base_position_m",
            &self.base_position_m,
            -2.0,
            2.0,
            "robot base beside the bed",
        );
        let tau = 2.0 * std::f64::consts::PI;
        c.range("base_yaw_rad", self.base_yaw_rad, -tau, tau, "base heading");
        c.section("ft_sensor", &self.ft_sensor);
        c.section("contact", &self.contact);
        c.optional("ft_fault", self.ft_fault.as_ref());
    }
}

/// Everything a sensor or an observer can read after a step. Ground truth is marked as such.
#[derive(Clone, Debug, Default)]
pub struct SimState {
    pub time_s: f64,
    pub step: u64,
    pub q_rad: JointVector,
    pub qd_rad_per_s: JointVector,
    /// Torque that reached the joints this step, gravity compensation excluded (N m).
    pub tau_commanded_nm: JointVector,
    pub actuation: ActuationFlags,
    pub world_from_probe: Isometry3<f64>,
    pub probe_twist_world: ProbeTwist,
    /// Raw F/T reading: sensor frame, about the sensor origin, with payload, bias and noise.
    pub ft_raw_sensor: Wrench,
    /// The arm's joint-torque estimate of every external wrench on it (contact and an operator's hand),
    /// probe frame, about the face centre: what the safety supervisor cross-checks the F/T sensor with.
    pub external_wrench_probe: Wrench,
    /// Ground truth: patient-on-probe wrench in the probe frame, about the face centre.
    pub true_contact_probe: Wrench,
    /// Ground truth: per-element contact.
    pub contact: ContactField,
}

impl SimState {
    /// Ground truth pressing force: the normal contact force along the probe's -z (N), positive pressing.
    pub fn true_pressing_force_n(&self) -> f64 {
        -self.true_contact_probe.force_n.z
    }
}

/// The simulated robot, probe, sensor and patient.
pub struct SimWorld {
    pub config: SimConfig,
    /// Robot model with the probe mounted (its mass on the last link, its face as [`PROBE_FRAME`]).
    pub model: RobotModel,
    pub probe: ProbeSpec,
    pub face: Vec<FaceElement>,
    pub subject: Subject,
    /// Shared, so that a camera frame formed on another thread can read it while the world steps on.
    pub body: std::sync::Arc<PatientBody>,
    world_from_base: Isometry3<f64>,
    probe_frame: ToolFrame,
    mount_frame: ToolFrame,
    payload: LinkInertia,
    physics: PhysicsWorld,
    links: [RigidBodyHandle; NDOF + 1],
    joint_handle: MultibodyJointHandle,
    region_bodies: Vec<RigidBodyHandle>,
    bed: ColliderHandle,
    torque: TorqueInterface,
    sensor: FtSensor,
    external_observer: ExternalWrenchObserver,
    friction: GazFriction,
    tau_request_nm: JointVector,
    hand_wrench_world: Wrench,
    prev_payload_vel: Option<(Vector3<f64>, Vector3<f64>)>,
    state: SimState,
}

impl SimWorld {
    /// Builds the world: the arm at its home posture, the probe mounted, the subject on the bed.
    /// `seed` drives the sensor's bias and noise.
    pub fn new(
        robot: &LoadedRobot,
        probe: ProbeSpec,
        subject: Subject,
        config: SimConfig,
        seed: u64,
    ) -> Result<Self, SimError> {
        probe.validate()?;
        subject.validate()?;
        crate::validate::validate_section("sim", &config)?;
        let mut model = robot.model.clone();
        let mount_name = robot.config.mount_frame.clone();
        let payload = probe.inertia();
        model.attach_tool(
            &mount_name,
            &payload,
            &[(PROBE_FRAME.to_string(), probe.mount_from_probe())],
        )?;
        let probe_frame = model.frame(PROBE_FRAME)?.clone();
        let mount_frame = model.frame(&mount_name)?.clone();
        let world_from_base = config.world_from_base();

        let mut physics = PhysicsWorld::new();
        physics.gravity = vec_to_rapier(&Vector3::new(0.0, 0.0, -GRAVITY_M_PER_S2));
        physics.integration_parameters = IntegrationParameters {
            dt: config.dt_s as f32,
            // One solver substep per 1 ms step. Rapier's default of 4 substeps serves rigid contact
            // stacks at 60 Hz; this world has no rigid contacts (the probe's contact is the soft model),
            // only the arm's joint limits, and rebuilding the multibody mass matrix per substep was
            // most of the step's cost.
            num_solver_iterations: 1,
            ..IntegrationParameters::default()
        };
        let q0 = robot.home_q();
        let poses = model.link_poses(&q0);
        let mut links = [RigidBodyHandle::invalid(); NDOF + 1];
        for (i, link) in model.links.iter().enumerate() {
            let world_from_link = world_from_base * poses[i];
            let builder = if i == 0 {
                RigidBodyBuilder::fixed()
            } else {
                RigidBodyBuilder::dynamic().can_sleep(false)
            };
            let inertia = link.inertia.inertia_com_kg_m2.map(|v| v as f32);
            let mprops = MassProperties::with_inertia_matrix(
                vec_to_rapier(&link.inertia.com_m),
                link.inertia.mass_kg as f32,
                rapier3d::prelude::Matrix::from_cols_array(&[
                    inertia[(0, 0)],
                    inertia[(1, 0)],
                    inertia[(2, 0)],
                    inertia[(0, 1)],
                    inertia[(1, 1)],
                    inertia[(2, 1)],
                    inertia[(0, 2)],
                    inertia[(1, 2)],
                    inertia[(2, 2)],
                ]),
            );
            let rb = builder
                .pose(pose_to_rapier(&world_from_link))
                .additional_mass_properties(mprops)
                .build();
            links[i] = physics.insert_body(rb);
        }
        let mut joint_handle = None;
        for (i, joint) in model.joints.iter().enumerate() {
            let axis = vec_to_rapier(&joint.axis.into_inner());
            let basis = GenericJoint::complete_ang_frame(axis);
            let frame2 = rapier3d::prelude::Pose::from_rotation(basis);
            let frame1 = pose_to_rapier(&joint.parent_from_joint) * frame2;
            let generic = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                .local_frame1(frame1)
                .local_frame2(frame2)
                .limits(
                    JointAxis::AngX,
                    [joint.limits.q_min_rad as f32, joint.limits.q_max_rad as f32],
                )
                .contacts_enabled(false)
                .build();
            joint_handle = physics.insert_multibody_joint(links[i], links[i + 1], generic);
        }
        let joint_handle = joint_handle
            .ok_or_else(|| SimError::invalid("Rapier refused the robot's multibody joints"))?;
        {
            let colliders = &physics.colliders;
            for &h in &links[1..] {
                physics.bodies[h].recompute_mass_properties_from_colliders(colliders);
            }
        }
        let body = PatientBody::from_subject(&subject);
        let mut region_bodies = Vec::new();
        for region in &body.regions {
            let h = physics.insert_body(RigidBodyBuilder::kinematic_position_based());
            physics.insert_collider(region_collider(region), Some(h));
            region_bodies.push(h);
        }
        // The bed: its top at z = 0 under the patient (seen by the cameras, touched by nothing).
        let (hx, hy, hz) = BED_HALF_EXTENTS_M;
        let bed = physics.insert_collider(
            ColliderBuilder::cuboid(hx as f32, hy as f32, hz as f32).translation(Vector::new(
                BED_CENTRE_X_M as f32,
                0.0,
                -hz as f32,
            )),
            None,
        );
        // Build the query structures now, so rays work before the first step.
        physics.detect_collisions(&(), &());
        let tau_max = JointVector::from_fn(|i, _| model.joints[i].limits.tau_max_nm);
        let sensor = FtSensor::new(config.ft_sensor.clone(), seed)?;
        let mut world = SimWorld {
            face: probe.face_elements(),
            torque: TorqueInterface::new(tau_max, robot.config.torque_rate_limit_nm_per_s),
            config,
            model,
            probe,
            subject,
            body: std::sync::Arc::new(body),
            world_from_base,
            probe_frame,
            mount_frame,
            payload,
            physics,
            links,
            joint_handle,
            region_bodies,
            bed,
            sensor,
            external_observer: ExternalWrenchObserver::new(seed),
            friction: robot.config.friction.clone(),
            tau_request_nm: JointVector::zeros(),
            hand_wrench_world: Wrench::ZERO,
            prev_payload_vel: None,
            state: SimState::default(),
        };
        {
            let (mb, _) = world
                .physics
                .multibody_joints
                .get_mut(world.joint_handle)
                .ok_or_else(|| SimError::invalid("robot multibody missing"))?;
            // Joint friction is modelled explicitly (Gaz); Rapier's default joint damping would add to it.
            mb.damping_mut().fill(0.0);
        }
        world.set_joint_positions(&q0)?;
        Ok(world)
    }

    pub fn state(&self) -> &SimState {
        &self.state
    }

    pub fn world_from_base(&self) -> &Isometry3<f64> {
        &self.world_from_base
    }

    pub fn probe_frame(&self) -> &ToolFrame {
        &self.probe_frame
    }

    pub fn mount_frame(&self) -> &ToolFrame {
        &self.mount_frame
    }

    /// The sensor's true bias (ground truth, for tests).
    pub fn true_sensor_bias(&self) -> Wrench {
        self.sensor.true_bias()
    }

    /// Gravity in the robot base frame.
    pub fn gravity_in_base(&self) -> Vector3<f64> {
        self.world_from_base.rotation.inverse() * Vector3::new(0.0, 0.0, -GRAVITY_M_PER_S2)
    }

    /// Places the arm at `q` at rest (a reset, not physics). Errors if `q` is outside the joint limits.
    pub fn set_joint_positions(&mut self, q: &JointVector) -> Result<(), SimError> {
        let (lo, hi) = self.model.position_limits();
        for i in 0..NDOF {
            if !(q[i].is_finite() && lo[i] <= q[i] && q[i] <= hi[i]) {
                return Err(SimError::invalid(format!(
                    "joint {} position {} is outside [{}, {}]",
                    i + 1,
                    q[i],
                    lo[i],
                    hi[i]
                )));
            }
        }
        let current = self.read_joints().0;
        let physics = &mut self.physics;
        let (mb, _) = physics
            .multibody_joints
            .get_mut(self.joint_handle)
            .ok_or_else(|| SimError::invalid("robot multibody missing"))?;
        let mut disp = vec![0.0f32; mb.ndofs()];
        for i in 0..NDOF {
            let link = mb
                .link(i + 1)
                .ok_or_else(|| SimError::invalid("robot link missing"))?;
            disp[link.assembly_id()] = (q[i] - current[i]) as f32;
        }
        mb.apply_displacements(&disp);
        mb.generalized_velocity_mut().fill(0.0);
        mb.forward_kinematics(&physics.bodies, true);
        mb.update_rigid_bodies(&mut physics.bodies, true);
        for &h in &self.links[1..] {
            let rb = &mut physics.bodies[h];
            rb.set_linvel(Vector::ZERO, false);
            rb.set_angvel(Vector::ZERO, false);
        }
        self.torque =
            TorqueInterface::new(self.torque.tau_max_nm, self.torque.tau_rate_max_nm_per_s);
        self.tau_request_nm = JointVector::zeros();
        self.prev_payload_vel = None;
        self.move_patient(self.state.time_s);
        self.refresh_state();
        Ok(())
    }

    /// The torque the controller asks for this step, excluding gravity (as with libfranka).
    pub fn command_torque(&mut self, tau_nm: &JointVector) {
        self.tau_request_nm = *tau_nm;
    }

    /// An operator's hand on the probe holder (world frame, about the probe-face origin), applied every
    /// step until changed. The hand grips the holder above the F/T sensor, so the sensor does not feel it:
    /// only its effect on the contact.
    pub fn set_hand_wrench(&mut self, wrench_world: Wrench) {
        self.hand_wrench_world = wrench_world;
    }

    /// Advances the world by one `dt_s`.
    pub fn step(&mut self) {
        let dt = self.config.dt_s;
        let (q, qd) = (self.state.q_rad, self.state.qd_rad_per_s);
        let (tau_cmd, flags) = self.torque.limit(&self.tau_request_nm, dt);
        let poses = self.model.link_poses(&q);
        let gravity = self
            .model
            .gravity_torques_at(&poses, &self.gravity_in_base());
        let friction = self.friction.torque(&qd);
        let tau_joint = tau_cmd + gravity - friction;

        // Joint torques as equal and opposite body torques about each joint axis; contact on the probe link.
        let axes = self.joint_axes_world(&poses);
        // Rapier keeps user forces and torques until cleared.
        for h in &self.links[1..] {
            let rb = &mut self.physics.bodies[*h];
            rb.reset_forces(false);
            rb.reset_torques(false);
        }
        for i in 0..NDOF {
            let t = vec_to_rapier(&(axes[i] * tau_joint[i]));
            self.physics.bodies[self.links[i + 1]].add_torque(t, false);
            if i > 0 {
                self.physics.bodies[self.links[i]].add_torque(-t, false);
            }
        }
        let probe_link = self.links[self.probe_frame.link];
        let rb = &mut self.physics.bodies[probe_link];
        let com = vec_from_rapier(rb.center_of_mass());
        let origin = self.state.world_from_probe.translation.vector;
        let f = self.state.contact.force_world_n + self.hand_wrench_world.force_n;
        let torque_about_com = self.state.contact.torque_world_nm
            + self.hand_wrench_world.torque_nm
            + (origin - com).cross(&f);
        rb.add_force(vec_to_rapier(&f), false);
        rb.add_torque(vec_to_rapier(&torque_about_com), false);

        self.move_patient(self.state.time_s + dt);
        self.physics.step();
        self.state.step += 1;
        // Time from the step count, not a running sum: exact and the same however it is reached.
        self.state.time_s = self.state.step as f64 * dt;
        self.state.tau_commanded_nm = tau_cmd;
        self.state.actuation = flags;
        self.refresh_state();
    }

    fn joint_axes_world(&self, poses: &[Isometry3<f64>; NDOF + 1]) -> [Vector3<f64>; NDOF] {
        std::array::from_fn(|i| {
            self.world_from_base.rotation
                * (poses[i + 1].rotation * self.model.joints[i].axis.into_inner())
        })
    }

    /// Kinematic patient regions to their breathing offset at `t_s`.
    fn move_patient(&mut self, t_s: f64) {
        for (region, &h) in self.body.regions.iter().zip(&self.region_bodies) {
            let (offset, _) = self.body.region_offset(region, t_s);
            self.physics.bodies[h].set_next_kinematic_translation(vec_to_rapier(&offset));
        }
    }

    /// Joint positions and velocities as Rapier integrated them.
    fn read_joints(&self) -> (JointVector, JointVector) {
        let mut q = JointVector::zeros();
        let mut qd = JointVector::zeros();
        if let Some((mb, _)) = self.physics.multibody_joints.get(self.joint_handle) {
            for i in 0..NDOF {
                if let Some(link) = mb.link(i + 1) {
                    // Revolute joints keep their angle in the AngX slot of the spatial coordinates.
                    q[i] = f64::from(link.joint.coords()[3]);
                    qd[i] = f64::from(mb.joint_velocity(link)[0]);
                }
            }
        }
        (q, qd)
    }

    /// `world_from_link` of every link as Rapier holds it (ground truth for the kinematics test).
    pub fn rapier_link_poses(&self) -> [Isometry3<f64>; NDOF + 1] {
        std::array::from_fn(|i| pose_from_rapier(self.physics.bodies[self.links[i]].position()))
    }

    /// Recomputes everything observable from the physics state: kinematics, contact, sensor reading.
    fn refresh_state(&mut self) {
        let (q, qd) = self.read_joints();
        self.state.q_rad = q;
        self.state.qd_rad_per_s = qd;
        let probe_rb = &self.physics.bodies[self.links[self.probe_frame.link]];
        let world_from_link = pose_from_rapier(probe_rb.position());
        let world_from_probe = world_from_link * self.probe_frame.link_from_frame;
        let angvel = vec_from_rapier(probe_rb.angvel());
        let origin = world_from_probe.translation.vector;
        let linvel = vec_from_rapier(probe_rb.velocity_at_point(vec_to_rapier(&origin)));
        self.state.world_from_probe = world_from_probe;
        self.state.probe_twist_world = ProbeTwist {
            linvel_m_per_s: linvel,
            angvel_rad_per_s: angvel,
        };
        compute_contact(
            &self.config.contact,
            &self.face,
            &world_from_probe,
            &self.state.probe_twist_world,
            &self.body,
            self.state.time_s,
            &mut self.state.contact,
        );
        let contact_world_about_probe = Wrench {
            force_n: self.state.contact.force_world_n,
            torque_nm: self.state.contact.torque_world_nm,
        };
        self.state.true_contact_probe =
            contact_world_about_probe.rotated(&world_from_probe.rotation.inverse());

        // The sensor: contact moved to the sensor origin, plus the payload's weight and inertia.
        let world_from_sensor = world_from_link * self.mount_frame.link_from_frame;
        let sensor_from_world = world_from_sensor.rotation.inverse();
        let payload_com_world = world_from_sensor * Point3::from(self.payload.com_m);
        let com_vel =
            vec_from_rapier(probe_rb.velocity_at_point(vec_to_rapier(&payload_com_world.coords)));
        let (com_acc, ang_acc) = match self.prev_payload_vel {
            Some((v0, w0)) => (
                (com_vel - v0) / self.config.dt_s,
                (angvel - w0) / self.config.dt_s,
            ),
            None => (Vector3::zeros(), Vector3::zeros()),
        };
        self.prev_payload_vel = Some((com_vel, angvel));
        let contact_sensor = contact_world_about_probe
            .about(&(world_from_sensor.translation.vector - origin))
            .rotated(&sensor_from_world);
        let motion = PayloadMotion {
            gravity_sensor: sensor_from_world * Vector3::new(0.0, 0.0, -GRAVITY_M_PER_S2),
            com_accel_sensor: sensor_from_world * com_acc,
            angvel_sensor: sensor_from_world * angvel,
            angaccel_sensor: sensor_from_world * ang_acc,
        };
        let ideal = ideal_reading(&self.payload, &motion, &contact_sensor);
        let clean = self.sensor.measure(&ideal);
        self.state.ft_raw_sensor = match &self.config.ft_fault {
            Some(fault) => fault.apply(
                self.state.time_s,
                self.config.dt_s,
                clean,
                self.state.ft_raw_sensor,
            ),
            None => clean,
        };
        let external_world = contact_world_about_probe + self.hand_wrench_world;
        self.state.external_wrench_probe = self
            .external_observer
            .measure(&external_world.rotated(&world_from_probe.rotation.inverse()));
    }

    /// Kinetic energy of the arm's links as Rapier integrates them (J).
    pub fn arm_kinetic_energy_j(&self) -> f64 {
        self.links[1..]
            .iter()
            .map(|h| f64::from(self.physics.bodies[*h].kinetic_energy()))
            .sum()
    }

    /// Height of the patient's Rapier colliders under world (x, y), found by a ray cast straight down
    /// (ground truth of the collision geometry; the contact model uses the same height maps).
    pub fn collider_height_m(&self, x: f64, y: f64) -> Option<f64> {
        let top = 2.0;
        let ray = Ray::new(
            vec_to_rapier(&Vector3::new(x, y, top)),
            Vector::new(0.0, 0.0, -1.0),
        );
        let filter = QueryFilter::default();
        self.physics
            .cast_ray(&ray, 10.0, true, filter)
            .map(|(_, toi)| top - f64::from(toi))
    }

    /// The first surface (patient skin or bed) a ray from `origin_world` along `direction_world` (unit)
    /// meets within `max_m`: distance, outward normal, and whether it is the bed.
    pub fn cast_ray(
        &self,
        origin_world: &Vector3<f64>,
        direction_world: &Vector3<f64>,
        max_m: f64,
    ) -> Option<RayHit> {
        let ray = Ray::new(vec_to_rapier(origin_world), vec_to_rapier(direction_world));
        self.physics
            .cast_ray_and_get_normal(&ray, max_m as f32, true, QueryFilter::default())
            .map(|(handle, hit)| RayHit {
                distance_m: f64::from(hit.time_of_impact),
                normal: vec_from_rapier(hit.normal),
                is_bed: handle == self.bed,
            })
    }

    /// A hash of the full observable state's bits: equal hashes mean bit-identical runs.
    pub fn state_bits_hash(&self, hasher: &mut impl std::hash::Hasher) {
        let s = &self.state;
        let p = s.world_from_probe.translation.vector;
        let r = s.world_from_probe.rotation.quaternion();
        for v in s
            .q_rad
            .iter()
            .chain(s.qd_rad_per_s.iter())
            .chain(s.tau_commanded_nm.iter())
            .chain(p.iter())
            .chain([r.w, r.i, r.j, r.k].iter())
            .chain(s.ft_raw_sensor.as_array().iter())
            .chain(s.true_contact_probe.as_array().iter())
        {
            hasher.write_u64(v.to_bits());
        }
    }
}

impl std::fmt::Debug for SimWorld {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimWorld")
            .field("subject", &self.subject.id)
            .field("probe", &self.probe.name)
            .field("time_s", &self.state.time_s)
            .finish_non_exhaustive()
    }
}

/// The built-in setup: the Panda of `assets/robots/panda.toml`, probe `assets/probes/PROBE.toml`, subject
/// preset `assets/subjects/SUBJECT.toml`, default [`SimConfig`].
pub fn shipped_world(probe: &str, subject: &str, seed: u64) -> Result<SimWorld, SimError> {
    let robot = crate::robot::config::RobotConfig::load(&crate::assets::robot())?;
    let probe = ProbeSpec::load(&crate::assets::probe(probe))?;
    let subject = Subject::load(&crate::assets::subject(subject))?;
    SimWorld::new(&robot, probe, subject, SimConfig::default(), seed)
}
