//! The robot description agrees with the published DH table, its Jacobian with finite differences, and
//! the kinematics controllers use with the link poses Rapier integrates.

use nalgebra::{Isometry3, Matrix4, Vector3};
use sono_sim::prelude::*;
use sono_sim::world::shipped_world;

/// Modified DH (Craig) of the Panda, from the Franka documentation (shared/design/reference-data.md):
/// (a_{i-1}, d_i, alpha_{i-1}); the last row is the flange.
const DH: [(f64, f64, f64); 8] = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.316, std::f64::consts::FRAC_PI_2),
    (0.0825, 0.0, std::f64::consts::FRAC_PI_2),
    (-0.0825, 0.384, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.0, std::f64::consts::FRAC_PI_2),
    (0.088, 0.0, std::f64::consts::FRAC_PI_2),
    (0.0, 0.107, 0.0),
];

fn dh_flange(q: &JointVector) -> Matrix4<f64> {
    let mut t = Matrix4::identity();
    for (i, &(a, d, alpha)) in DH.iter().enumerate() {
        let theta = if i < 7 { q[i] } else { 0.0 };
        let (ct, st, ca, sa) = (theta.cos(), theta.sin(), alpha.cos(), alpha.sin());
        #[rustfmt::skip]
        let step = Matrix4::new(
            ct, -st, 0.0, a,
            st * ca, ct * ca, -sa, -d * sa,
            st * sa, ct * sa, ca, d * ca,
            0.0, 0.0, 0.0, 1.0,
        );
        t *= step;
    }
    t
}

fn model() -> RobotModel {
    RobotConfig::load(&sono_sim::assets::robot()).unwrap().model
}

fn configurations() -> Vec<JointVector> {
    vec![
        JointVector::zeros().map(|_| 0.0)
            + JointVector::from_row_slice(&[0.0, 0.0, 0.0, -0.0698, 0.0, 0.0, 0.0]),
        JointVector::from_row_slice(&[0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]),
        JointVector::from_row_slice(&[1.2, 0.4, -0.7, -1.9, 0.8, 2.4, -1.5]),
        JointVector::from_row_slice(&[-2.5, 1.5, 2.2, -0.5, -2.0, 0.3, 2.8]),
    ]
}

#[test]
fn flange_pose_matches_dh_table() {
    let m = model();
    let flange = m.frame("panda_flange").unwrap().clone();
    for q in configurations() {
        let fk = m.frame_pose(&q, &flange).to_homogeneous();
        let dh = dh_flange(&q);
        let err = (fk - dh).abs().max();
        assert!(
            err < 1e-9,
            "FK differs from DH by {err:e} at q = {q:?}\nFK {fk}\nDH {dh}"
        );
    }
    // A known value: at q = 0 (joint 4 at its upper limit of about 0) the flange is 0.088 m forward and
    // 0.333 + 0.316 + 0.384 - 0.107 = 0.926 m up, facing down.
    let q0 = JointVector::zeros();
    let p = m.frame_pose(&q0, &flange).translation.vector;
    assert!((p - Vector3::new(0.088, 0.0, 0.926)).norm() < 1e-9, "{p}");
}

#[test]
fn jacobian_matches_finite_differences() {
    let m = model();
    let flange = m.frame("panda_flange").unwrap().clone();
    let h = 1e-6;
    for q in configurations() {
        let jac = m.frame_jacobian(&q, &flange);
        let x0: Isometry3<f64> = m.frame_pose(&q, &flange);
        for i in 0..NDOF {
            let mut qp = q;
            qp[i] += h;
            let mut qm = q;
            qm[i] -= h;
            let (xp, xm) = (m.frame_pose(&qp, &flange), m.frame_pose(&qm, &flange));
            let v = (xp.translation.vector - xm.translation.vector) / (2.0 * h);
            let w = (xp.rotation * xm.rotation.inverse()).scaled_axis() / (2.0 * h);
            let col = jac.column(i);
            assert!(
                (col.fixed_rows::<3>(0) - v).norm() < 1e-6,
                "linear column {i} at {q:?}"
            );
            assert!(
                (col.fixed_rows::<3>(3) - w).norm() < 1e-6,
                "angular column {i} at {q:?}"
            );
        }
        let _ = x0;
    }
}

#[test]
fn model_kinematics_match_rapier_link_poses_while_moving() {
    let mut world = shipped_world("linear_l11_5", "default", 1).unwrap();
    // Drive every joint with a varying torque for half a second, then compare.
    for k in 0..500 {
        let t = k as f64 * 1e-3;
        let tau = JointVector::from_fn(|i, _| (3.0 - 0.3 * i as f64) * (7.0 * t + i as f64).sin());
        world.command_torque(&tau);
        world.step();
    }
    let q = world.state().q_rad;
    let moved = (q - world.model.position_limits().0).norm();
    assert!(moved > 0.0);
    let model_poses = world.model.link_poses(&q);
    let rapier = world.rapier_link_poses();
    for i in 0..=NDOF {
        let model_world = world.world_from_base() * model_poses[i];
        let dp = (model_world.translation.vector - rapier[i].translation.vector).norm();
        let da = model_world.rotation.angle_to(&rapier[i].rotation);
        // Rapier integrates in f32: agreement to about 1e-5.
        assert!(
            dp < 2e-5 && da < 5e-5,
            "link {i}: {dp:e} m, {da:e} rad apart"
        );
    }
}

#[test]
fn gravity_compensated_arm_holds_its_pose_and_uncompensated_sags() {
    let mut world = shipped_world("linear_l11_5", "default", 2).unwrap();
    let q0 = world.state().q_rad;
    let p0 = world.state().world_from_probe.translation.vector;
    for _ in 0..2000 {
        world.command_torque(&JointVector::zeros());
        world.step();
    }
    let drift_m = (world.state().world_from_probe.translation.vector - p0).norm();
    let dq = (world.state().q_rad - q0).amax();
    assert!(
        drift_m < 1e-3,
        "probe drifted {drift_m} m in 2 s with zero command"
    );
    assert!(dq < 2e-3, "joints drifted {dq} rad");

    // Cancelling the compensation from the command side must let the arm fall: proves the test can fail.
    let mut world = shipped_world("linear_l11_5", "default", 2).unwrap();
    for _ in 0..500 {
        let g = world
            .model
            .gravity_torques(&world.state().q_rad, &world.gravity_in_base());
        world.command_torque(&(-g));
        world.step();
    }
    let sag = (world.state().world_from_probe.translation.vector - p0).norm();
    assert!(
        sag > 0.05,
        "without compensation the probe moved only {sag} m"
    );
}
