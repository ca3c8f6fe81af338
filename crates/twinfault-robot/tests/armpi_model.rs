//! The ArmPi FPV URDF from robots/ loads into the expected chain, and its forward kinematics
//! matches hand-computed values.

use std::path::Path;

use twinfault_robot::{ChainSpec, RobotModel};

const URDF: &str = include_str!("../../../robots/armpi_fpv/armpi_fpv.urdf");

fn armpi() -> RobotModel {
    let spec = ChainSpec {
        actuated: (1..=5).map(|j| format!("joint{j}")).collect(),
        end_effector: "gripper_base".into(),
    };
    RobotModel::from_urdf_str(URDF, Path::new("armpi_fpv.urdf"), &spec).unwrap()
}

#[test]
fn zero_pose_end_effector_is_the_sum_of_the_joint_offsets() {
    let robot = armpi();
    let p = robot.end_effector(&[0.0; 5]);
    // 0.028505 + 0.0361 + 0.10048 + 0.094714 + 0.05071 = 0.310509 m (the README's 0.3105 m).
    assert!(p.x.abs() < 1e-12 && p.y.abs() < 1e-12, "{p:?}");
    assert!((p.z - 0.310509).abs() < 1e-6, "{p:?}");
    assert!((p.z - 0.3105).abs() < 1e-5);
}

#[test]
fn chain_structure_and_composite_masses() {
    let robot = armpi();
    assert_eq!(robot.dof(), 5);
    assert_eq!(
        robot.joint_names(),
        ["joint1", "joint2", "joint3", "joint4", "joint5"]
    );
    assert_eq!(robot.end_effector_body, 5);
    // base_link's inertial is commented out: a massless root.
    assert_eq!(robot.root.mass, 0.0);
    // link4 carries the fixed camera_link.
    let b4 = &robot.joints[3].body;
    assert!(b4.links.contains(&"camera_link".to_string()));
    assert!((b4.mass - (0.0306426339078366 + 0.013338478094918)).abs() < 1e-12);
    // link5 carries the gripper base and the locked jaw linkage (continuous + revolute joints).
    let b5 = &robot.joints[4].body;
    for l in [
        "gripper_base",
        "r_link",
        "r_in_link",
        "l_out_link",
        "grasping_frame",
    ] {
        assert!(b5.links.contains(&l.to_string()), "{l} in {:?}", b5.links);
    }
    let total: f64 = robot.joints.iter().map(|j| j.body.mass).sum();
    assert!(total > 0.15 && total < 0.3, "{total}");
    for j in &robot.joints {
        assert!(
            j.body.inertia.symmetric_eigenvalues().min() > 0.0,
            "{}",
            j.name
        );
    }
}

#[test]
fn forward_kinematics_matches_a_hand_computed_pose() {
    let robot = armpi();
    // Yaw 90°: the arm's pitch plane turns from y-z to x-z. Pitch joint2 by +90° about x:
    // everything above joint2 (0.310509 - 0.064605 m) points along -y before the yaw.
    let l = 0.310509 - 0.064605;
    let p = robot.end_effector(&[0.0, std::f64::consts::FRAC_PI_2, 0.0, 0.0, 0.3]);
    assert!(
        (p.x).abs() < 1e-12 && (p.y + l).abs() < 1e-12 && (p.z - 0.064605).abs() < 1e-12,
        "{p:?}"
    );
    let p = robot.end_effector(&[
        std::f64::consts::FRAC_PI_2,
        std::f64::consts::FRAC_PI_2,
        0.0,
        0.0,
        0.0,
    ]);
    assert!((p.x - l).abs() < 1e-12 && p.y.abs() < 1e-12, "{p:?}");
    // Joint 5 is a roll about the tool axis through the end-effector point: no effect on it.
    let a = robot.end_effector(&[0.3, -0.4, 0.5, 0.6, 0.0]);
    let b = robot.end_effector(&[0.3, -0.4, 0.5, 0.6, 1.5]);
    assert!((a - b).norm() < 1e-15);
    // The body poses agree with end_effector().
    let poses = robot.body_poses(&[0.3, -0.4, 0.5, 0.6, 0.2]);
    let via = (poses[5] * robot.end_effector_offset).translation.vector;
    assert!((via - robot.end_effector(&[0.3, -0.4, 0.5, 0.6, 0.2])).norm() < 1e-15);
}

#[test]
fn fewer_actuated_joints_lock_the_others() {
    let spec = ChainSpec {
        actuated: vec!["joint1".into(), "joint3".into()],
        end_effector: "gripper_base".into(),
    };
    let robot = RobotModel::from_urdf_str(URDF, Path::new("a.urdf"), &spec).unwrap();
    assert_eq!(robot.dof(), 2);
    // joint2 locked at 0: body 1 holds link1 and link2.
    assert_eq!(robot.joints[0].body.links, ["link1", "link2"]);
    let full = armpi().end_effector(&[0.2, 0.0, 0.7, 0.0, 0.0]);
    let reduced = robot.end_effector(&[0.2, 0.7]);
    assert!((full - reduced).norm() < 1e-12);
}

/// Gravity's torque about each joint is the derivative of the potential energy: τ_j = −∂V/∂q_j
/// with V = −Σ m_b g·c_b, checked by central differences of the bodies' centres of mass in a
/// bent pose; at the upright zero pose the pitch joints carry little torque compared with the
/// arm stretched out horizontally.
#[test]
fn gravity_torques_are_the_gradient_of_the_potential_energy() {
    let robot = armpi();
    let g = nalgebra::Vector3::new(0.0, 0.0, -9.81);
    let potential = |q: &[f64]| -> f64 {
        let poses = robot.body_poses(q);
        (1..poses.len())
            .map(|b| {
                let body = robot.body(b);
                let c = poses[b] * nalgebra::Point3::from(body.com);
                -body.mass * g.dot(&c.coords)
            })
            .sum()
    };
    let q = [0.4, -0.7, 0.9, 0.5, 0.2];
    let tau = robot.gravity_torques(&q, &g);
    for j in 0..5 {
        let h = 1e-6;
        let (mut up, mut down) = (q, q);
        up[j] += h;
        down[j] -= h;
        let numeric = -(potential(&up) - potential(&down)) / (2.0 * h);
        assert!(
            (tau[j] - numeric).abs() < 1e-7,
            "joint {j}: {} vs {numeric}",
            tau[j]
        );
    }
    // The base yaw (a vertical axis) carries no gravity torque.
    assert!(tau[0].abs() < 1e-12, "{tau:?}");
    let flat = robot.gravity_torques(&[0.0, 1.5, 0.0, 0.0, 0.0], &g);
    let upright = robot.gravity_torques(&[0.0; 5], &g);
    assert!(
        flat[1].abs() > 10.0 * upright[1].abs().max(1e-4),
        "{flat:?} {upright:?}"
    );
}
