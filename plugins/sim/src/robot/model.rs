//! The robot's kinematic and inertial description, read once from URDF, from which everything else is
//! derived: forward kinematics and Jacobians for controllers, gravity torques for the Franka-like
//! compensation, and the Rapier multibody the simulation integrates.
//!
//! Frames: `base` is the URDF root link; link `i` is the child of joint `i`. Fixed joints are merged into
//! their parent link (mass properties combined), their frames kept as named [`ToolFrame`]s.

use std::path::Path;

use nalgebra::{Isometry3, Matrix3, SMatrix, SVector, Translation3, Unit, UnitQuaternion, Vector3};

use crate::error::SimError;

/// Actuated joints of the Panda.
pub const NDOF: usize = 7;
/// A vector with one entry per actuated joint (rad, rad/s or N m).
pub type JointVector = SVector<f64, NDOF>;
/// Geometric Jacobian: rows are (linear velocity; angular velocity) in the base frame.
pub type Jacobian = SMatrix<f64, 6, NDOF>;

/// Mass properties of one rigid link, in that link's frame.
#[derive(Clone, Debug, PartialEq)]
pub struct LinkInertia {
    pub mass_kg: f64,
    /// Centre of mass in the link frame (m).
    pub com_m: Vector3<f64>,
    /// Inertia about the centre of mass, link axes (kg m^2).
    pub inertia_com_kg_m2: Matrix3<f64>,
}

impl LinkInertia {
    pub fn zero() -> Self {
        Self {
            mass_kg: 0.0,
            com_m: Vector3::zeros(),
            inertia_com_kg_m2: Matrix3::zeros(),
        }
    }

    /// This body and `other` (given in its own frame, placed at `self_from_other`) as one rigid body.
    pub fn combined(&self, other: &LinkInertia, self_from_other: &Isometry3<f64>) -> LinkInertia {
        let m = self.mass_kg + other.mass_kg;
        if m <= 0.0 {
            return LinkInertia::zero();
        }
        let other_com = self_from_other.transform_point(&other.com_m.into()).coords;
        let com = (self.com_m * self.mass_kg + other_com * other.mass_kg) / m;
        let rot = self_from_other.rotation.to_rotation_matrix();
        let other_inertia = rot.matrix() * other.inertia_com_kg_m2 * rot.matrix().transpose();
        let shift = |mass: f64, d: Vector3<f64>| {
            mass * (Matrix3::identity() * d.dot(&d) - d * d.transpose())
        };
        let inertia = self.inertia_com_kg_m2
            + shift(self.mass_kg, self.com_m - com)
            + other_inertia
            + shift(other.mass_kg, other_com - com);
        LinkInertia {
            mass_kg: m,
            com_m: com,
            inertia_com_kg_m2: inertia,
        }
    }
}

/// Limits of one revolute joint, from the URDF `<limit>` element.
#[derive(Clone, Debug, PartialEq)]
pub struct JointLimits {
    pub q_min_rad: f64,
    pub q_max_rad: f64,
    pub qd_max_rad_per_s: f64,
    pub tau_max_nm: f64,
}

/// One actuated revolute joint.
#[derive(Clone, Debug, PartialEq)]
pub struct RevoluteJoint {
    pub name: String,
    /// Joint frame at q = 0 in the parent link's frame (the URDF `<origin>`).
    pub parent_from_joint: Isometry3<f64>,
    /// Rotation axis in the joint frame.
    pub axis: Unit<Vector3<f64>>,
    pub limits: JointLimits,
}

/// A named frame rigidly attached to a link (a merged fixed joint, or a tool frame added later).
#[derive(Clone, Debug, PartialEq)]
pub struct ToolFrame {
    pub name: String,
    /// Index into [`RobotModel::links`].
    pub link: usize,
    pub link_from_frame: Isometry3<f64>,
}

/// One rigid body of the chain after fixed joints are merged.
#[derive(Clone, Debug, PartialEq)]
pub struct Link {
    pub name: String,
    pub inertia: LinkInertia,
}

/// A serial chain of [`NDOF`] revolute joints with its links and named frames.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotModel {
    pub name: String,
    /// `links[0]` is the base; `links[i]` the child of `joints[i - 1]`.
    pub links: Vec<Link>,
    pub joints: Vec<RevoluteJoint>,
    pub frames: Vec<ToolFrame>,
}

/// Standard gravity along world -z (m/s^2).
pub const GRAVITY_M_PER_S2: f64 = 9.81;

impl RobotModel {
    /// Reads a URDF file. Errors name the file and what is wrong with it.
    pub fn from_urdf_file(path: &Path) -> Result<Self, SimError> {
        let text = std::fs::read_to_string(path).map_err(|e| SimError::io(path, e))?;
        Self::from_urdf_str(&text).map_err(|e| e.in_file(path))
    }

    /// Parses URDF text: a serial chain of exactly [`NDOF`] revolute joints plus any fixed joints.
    pub fn from_urdf_str(text: &str) -> Result<Self, SimError> {
        let robot = urdf_rs::read_from_string(text)
            .map_err(|e| SimError::invalid(format!("not valid URDF: {e}")))?;
        let children_of = |link: &str| -> Vec<&urdf_rs::Joint> {
            robot
                .joints
                .iter()
                .filter(|j| j.parent.link == link)
                .collect()
        };
        let root = robot
            .links
            .iter()
            .find(|l| !robot.joints.iter().any(|j| j.child.link == l.name))
            .ok_or_else(|| SimError::invalid("URDF has no root link (every link is a child)"))?;
        let link_inertia = |name: &str| -> Result<LinkInertia, SimError> {
            let link =
                robot.links.iter().find(|l| l.name == name).ok_or_else(|| {
                    SimError::invalid(format!("joint names unknown link `{name}`"))
                })?;
            let i = &link.inertial;
            let inertia = Matrix3::new(
                i.inertia.ixx,
                i.inertia.ixy,
                i.inertia.ixz, //
                i.inertia.ixy,
                i.inertia.iyy,
                i.inertia.iyz, //
                i.inertia.ixz,
                i.inertia.iyz,
                i.inertia.izz,
            );
            let link_from_inertial = urdf_pose(&i.origin);
            let body = LinkInertia {
                mass_kg: i.mass.value,
                com_m: Vector3::zeros(),
                inertia_com_kg_m2: inertia,
            };
            if !(i.mass.value >= 0.0 && i.mass.value.is_finite()) {
                return Err(SimError::invalid(format!(
                    "link `{name}`: mass must be finite and non-negative, got {}",
                    i.mass.value
                )));
            }
            Ok(LinkInertia::zero().combined(&body, &link_from_inertial))
        };

        let mut model = RobotModel {
            name: robot.name.clone(),
            links: vec![Link {
                name: root.name.clone(),
                inertia: link_inertia(&root.name)?,
            }],
            joints: Vec::new(),
            frames: Vec::new(),
        };
        // Walk the chain from the root; fixed children merge into the current link.
        let mut stack: Vec<(String, usize, Isometry3<f64>)> =
            vec![(root.name.clone(), 0, Isometry3::identity())];
        while let Some((link_name, body, body_from_link)) = stack.pop() {
            let children = children_of(&link_name);
            let actuated = children
                .iter()
                .filter(|j| !matches!(j.joint_type, urdf_rs::JointType::Fixed))
                .count();
            if actuated > 1 {
                return Err(SimError::invalid(format!(
                    "link `{link_name}` has {actuated} moving child joints; a serial chain is expected"
                )));
            }
            for joint in children {
                let origin = urdf_pose(&joint.origin);
                match joint.joint_type {
                    urdf_rs::JointType::Fixed => {
                        let body_from_child = body_from_link * origin;
                        let child_inertia = link_inertia(&joint.child.link)?;
                        let merged = model.links[body]
                            .inertia
                            .combined(&child_inertia, &body_from_child);
                        model.links[body].inertia = merged;
                        model.frames.push(ToolFrame {
                            name: joint.child.link.clone(),
                            link: body,
                            link_from_frame: body_from_child,
                        });
                        stack.push((joint.child.link.clone(), body, body_from_child));
                    }
                    urdf_rs::JointType::Revolute => {
                        let axis =
                            Vector3::new(joint.axis.xyz[0], joint.axis.xyz[1], joint.axis.xyz[2]);
                        let axis = Unit::try_new(axis, 1e-9).ok_or_else(|| {
                            SimError::invalid(format!("joint `{}` has a zero axis", joint.name))
                        })?;
                        let l = &joint.limit;
                        if !(l.lower < l.upper && l.effort > 0.0 && l.velocity > 0.0) {
                            return Err(SimError::invalid(format!(
                                "joint `{}`: limits need lower < upper and positive effort and velocity",
                                joint.name
                            )));
                        }
                        model.joints.push(RevoluteJoint {
                            name: joint.name.clone(),
                            parent_from_joint: body_from_link * origin,
                            axis,
                            limits: JointLimits {
                                q_min_rad: l.lower,
                                q_max_rad: l.upper,
                                qd_max_rad_per_s: l.velocity,
                                tau_max_nm: l.effort,
                            },
                        });
                        model.links.push(Link {
                            name: joint.child.link.clone(),
                            inertia: link_inertia(&joint.child.link)?,
                        });
                        stack.push((
                            joint.child.link.clone(),
                            model.links.len() - 1,
                            Isometry3::identity(),
                        ));
                    }
                    ref other => {
                        return Err(SimError::invalid(format!(
                            "joint `{}` is {other:?}; only revolute and fixed joints are supported",
                            joint.name
                        )));
                    }
                }
            }
        }
        if model.joints.len() != NDOF {
            return Err(SimError::invalid(format!(
                "expected a serial chain of {NDOF} revolute joints, found {}",
                model.joints.len()
            )));
        }
        Ok(model)
    }

    /// Mounts a tool on a named frame: its mass joins that frame's link and its frames become named frames.
    pub fn attach_tool(
        &mut self,
        mount_frame: &str,
        tool_inertia_in_mount: &LinkInertia,
        tool_frames: &[(String, Isometry3<f64>)],
    ) -> Result<(), SimError> {
        let mount = self.frame(mount_frame)?.clone();
        let merged = self.links[mount.link]
            .inertia
            .combined(tool_inertia_in_mount, &mount.link_from_frame);
        self.links[mount.link].inertia = merged;
        for (name, mount_from_frame) in tool_frames {
            self.frames.push(ToolFrame {
                name: name.clone(),
                link: mount.link,
                link_from_frame: mount.link_from_frame * mount_from_frame,
            });
        }
        Ok(())
    }

    /// A named frame, or an error listing the ones there are.
    pub fn frame(&self, name: &str) -> Result<&ToolFrame, SimError> {
        self.frames.iter().find(|f| f.name == name).ok_or_else(|| {
            let known: Vec<&str> = self.frames.iter().map(|f| f.name.as_str()).collect();
            SimError::invalid(format!("no frame `{name}` on the robot (known: {known:?})"))
        })
    }

    /// `base_from_link` for every link, at joint positions `q`.
    pub fn link_poses(&self, q: &JointVector) -> [Isometry3<f64>; NDOF + 1] {
        let mut poses = [Isometry3::identity(); NDOF + 1];
        for (i, joint) in self.joints.iter().enumerate() {
            let rot = UnitQuaternion::from_axis_angle(&joint.axis, q[i]);
            poses[i + 1] = poses[i]
                * joint.parent_from_joint
                * Isometry3::from_parts(Translation3::identity(), rot);
        }
        poses
    }

    /// `base_from_frame` of a named frame.
    pub fn frame_pose(&self, q: &JointVector, frame: &ToolFrame) -> Isometry3<f64> {
        self.link_poses(q)[frame.link] * frame.link_from_frame
    }

    /// Geometric Jacobian of a point fixed to `link` (given in the base frame at `q`), (v; omega) rows.
    pub fn point_jacobian(
        poses: &[Isometry3<f64>; NDOF + 1],
        joints: &[RevoluteJoint],
        link: usize,
        point_base: &Vector3<f64>,
    ) -> Jacobian {
        let mut jac = Jacobian::zeros();
        for i in 0..link.min(NDOF) {
            let joint = &joints[i];
            // Joint i's frame coincides with the child link frame's origin and axis.
            let z = poses[i + 1].rotation * joint.axis.into_inner();
            let o = poses[i + 1].translation.vector;
            let lin = z.cross(&(point_base - o));
            jac.fixed_view_mut::<3, 1>(0, i).copy_from(&lin);
            jac.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
        }
        jac
    }

    /// Geometric Jacobian of a named frame's origin, (v; omega) rows in the base frame.
    pub fn frame_jacobian(&self, q: &JointVector, frame: &ToolFrame) -> Jacobian {
        let poses = self.link_poses(q);
        let p = (poses[frame.link] * frame.link_from_frame)
            .translation
            .vector;
        Self::point_jacobian(&poses, &self.joints, frame.link, &p)
    }

    /// Joint torques that hold the arm still against gravity, `g(q)`, for gravity `gravity_base` (m/s^2)
    /// expressed in the base frame. This is what the Franka controller adds to every command.
    pub fn gravity_torques(&self, q: &JointVector, gravity_base: &Vector3<f64>) -> JointVector {
        self.gravity_torques_at(&self.link_poses(q), gravity_base)
    }

    /// [`RobotModel::gravity_torques`] from link poses already computed for this `q`.
    pub fn gravity_torques_at(
        &self,
        poses: &[Isometry3<f64>; NDOF + 1],
        gravity_base: &Vector3<f64>,
    ) -> JointVector {
        let mut tau = JointVector::zeros();
        for (l, link) in self.links.iter().enumerate().skip(1) {
            let com = poses[l].transform_point(&link.inertia.com_m.into()).coords;
            let jac = Self::point_jacobian(poses, &self.joints, l, &com);
            let weight = gravity_base * link.inertia.mass_kg;
            tau -= jac.fixed_rows::<3>(0).transpose() * weight;
        }
        tau
    }

    /// Joint-space inertia matrix `M(q)` (kg m^2), from the links' mass properties: the sum over links of
    /// `Jv^T m Jv + Jw^T R I R^T Jw` at each centre of mass.
    pub fn mass_matrix(&self, q: &JointVector) -> SMatrix<f64, NDOF, NDOF> {
        let poses = self.link_poses(q);
        let mut m = SMatrix::<f64, NDOF, NDOF>::zeros();
        for (l, link) in self.links.iter().enumerate().skip(1) {
            let com = poses[l].transform_point(&link.inertia.com_m.into()).coords;
            let jac = Self::point_jacobian(&poses, &self.joints, l, &com);
            let jv = jac.fixed_rows::<3>(0);
            let jw = jac.fixed_rows::<3>(3);
            let r = poses[l].rotation.to_rotation_matrix().into_inner();
            let inertia_base = r * link.inertia.inertia_com_kg_m2 * r.transpose();
            m += jv.transpose() * jv * link.inertia.mass_kg + jw.transpose() * inertia_base * jw;
        }
        m
    }

    /// Joint limits as vectors (min, max) in rad.
    pub fn position_limits(&self) -> (JointVector, JointVector) {
        (
            JointVector::from_fn(|i, _| self.joints[i].limits.q_min_rad),
            JointVector::from_fn(|i, _| self.joints[i].limits.q_max_rad),
        )
    }
}

/// A URDF `<origin>`: translation, then fixed-axis roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll)).
fn urdf_pose(p: &urdf_rs::Pose) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p.xyz[0], p.xyz[1], p.xyz[2]),
        UnitQuaternion::from_euler_angles(p.rpy[0], p.rpy[1], p.rpy[2]),
    )
}
