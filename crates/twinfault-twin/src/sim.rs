//! The rapier multibody of a [`RobotModel`] with one position servo per actuated joint, and the
//! step API a filter can drive (set the joint state, apply commands, advance, read back).

use std::collections::VecDeque;

use nalgebra::{Isometry3, Matrix3, Vector3};
use rapier3d::prelude::*;
use twinfault_robot::RobotModel;

use crate::config::ServoConfig;

/// Physical parameters of one simulation (after randomization).
#[derive(Debug, Clone, PartialEq)]
pub struct SimParams {
    /// Servo of each actuated joint.
    pub servos: Vec<ServoConfig>,
    /// Factor on the mass and inertia of each moving body.
    pub mass_scale: Vec<f64>,
    /// Sample time (s).
    pub dt: f64,
    /// rapier solver iterations per sample; each is a sub-step of `dt / solver_iterations`.
    pub solver_iterations: usize,
    /// Gravity along -z (m/s²).
    pub gravity: f64,
}

impl SimParams {
    /// The nominal parameters: the same servo on every joint, nominal masses.
    pub fn nominal(
        robot: &RobotModel,
        servo: &ServoConfig,
        dt: f64,
        solver_iterations: usize,
        gravity: f64,
    ) -> Self {
        Self {
            servos: vec![servo.clone(); robot.dof()],
            mass_scale: vec![1.0; robot.dof()],
            dt,
            solver_iterations,
            gravity,
        }
    }
}

/// Joint state of the arm: positions (rad) and velocities (rad/s) of the actuated joints.
#[derive(Debug, Clone, PartialEq)]
pub struct JointState {
    /// Joint angles (rad).
    pub q: Vec<f64>,
    /// Joint velocities (rad/s).
    pub qd: Vec<f64>,
}

/// The servo loops' own state besides the joints: what, with [`JointState`], makes the next step
/// of an [`ArmSim`] a function of its inputs.
#[derive(Debug, Clone, PartialEq)]
pub struct ServoMemory {
    /// Rate-limited set-point of each servo (rad).
    pub setpoint: Vec<f64>,
    /// The angle each servo holds inside its deadband (`None` while it drives).
    pub hold: Vec<Option<f64>>,
    /// Commands sent but not yet arrived, oldest first: one per sample of transport delay.
    pub pending: Vec<VecDeque<f64>>,
}

/// Set-point moves smaller than this (rad) count as a set-point at rest.
const SETPOINT_REST: f64 = 1e-9;

/// A simulated arm.
pub struct ArmSim {
    robot: RobotModel,
    params: SimParams,
    world: PhysicsWorld,
    /// The multibody joint of each actuated joint (revolute, or fixed while locked).
    handles: Vec<MultibodyJointHandle>,
    /// Generalized coordinate of each actuated joint (`None` while locked).
    dof: Vec<Option<usize>>,
    /// Set-points, deadband holds and commands in transit.
    servo: ServoMemory,
    /// Transport delay of each servo in samples.
    delay_steps: Vec<usize>,
    locked: Vec<Option<f64>>,
}

impl std::fmt::Debug for ArmSim {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ArmSim")
            .field("dof", &self.handles.len())
            .field("servo", &self.servo)
            .field("locked", &self.locked)
            .finish_non_exhaustive()
    }
}

fn vec3(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x as Real, v.y as Real, v.z as Real)
}

fn pose(iso: &Isometry3<f64>) -> Pose {
    let q = iso.rotation.quaternion();
    Pose::from_parts(
        vec3(&iso.translation.vector),
        Rotation::from_xyzw(q.i as Real, q.j as Real, q.k as Real, q.w as Real).normalize(),
    )
}

fn mat3(m: &Matrix3<f64>) -> Matrix {
    // glam matrices are column-major.
    Matrix::from_cols(
        vec3(&m.column(0).into_owned()),
        vec3(&m.column(1).into_owned()),
        vec3(&m.column(2).into_owned()),
    )
}

/// Index of the revolute DOF in a joint's spatial coordinates (`AngX`).
const ANG_X: usize = 3;

/// Builds the rapier world: a fixed root, one dynamic body per actuated joint with the composite
/// mass properties of the links it carries, and a motorized revolute multibody joint each — or a
/// fixed one at the lock angle for a locked joint.
fn build_world(
    robot: &RobotModel,
    params: &SimParams,
    locked: &[Option<f64>],
    setpoint: &[f64],
) -> (PhysicsWorld, Vec<MultibodyJointHandle>, Vec<Option<usize>>) {
    let n = robot.dof();
    let mut world = PhysicsWorld::new();
    world.gravity = Vector::new(0.0, 0.0, -params.gravity as Real);
    world.integration_parameters.dt = params.dt as Real;
    world.integration_parameters.num_solver_iterations = params.solver_iterations;

    let q: Vec<f64> = locked.iter().map(|l| l.unwrap_or(0.0)).collect();
    let poses = robot.body_poses(&q);
    let root = world
        .bodies
        .insert(RigidBodyBuilder::fixed().pose(pose(&poses[0])).build());
    let mut parent = root;
    let mut handles = Vec::with_capacity(n);
    let mut dof = Vec::with_capacity(n);
    let mut next_dof = 0;
    for (i, joint) in robot.joints.iter().enumerate() {
        let body = &joint.body;
        let s = params.mass_scale[i];
        let mprops = MassProperties::with_inertia_matrix(
            vec3(&body.com),
            (body.mass * s) as Real,
            mat3(&(body.inertia * s)),
        );
        let rb = RigidBodyBuilder::dynamic()
            .pose(pose(&poses[i + 1]))
            .additional_mass_properties(mprops)
            .can_sleep(false)
            .build();
        let child = world.bodies.insert(rb);
        // Revolute joints turn about the x axis of their joint frames: rotate +X onto the URDF
        // axis on both sides, so that frame1 * Rx(θ) * frame2⁻¹ = origin * R(axis, θ).
        let align = Rotation::from_rotation_arc(Vector::X, vec3(&joint.axis.into_inner()));
        let frame1 = pose(&joint.origin) * Pose::from_rotation(align);
        let frame2 = Pose::from_rotation(align);
        let data = match locked[i] {
            Some(angle) => {
                // A jammed joint is a rigid connection at its angle: exact in reduced coordinates.
                let at = Pose::from_rotation(Rotation::from_axis_angle(Vector::X, angle as Real));
                dof.push(None);
                GenericJointBuilder::new(JointAxesMask::all())
                    .local_frame1(frame1 * at)
                    .local_frame2(frame2)
                    .build()
            }
            None => {
                let servo = &params.servos[i];
                let mut builder = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                    .local_frame1(frame1)
                    .local_frame2(frame2)
                    .motor_model(JointAxis::AngX, MotorModel::ForceBased)
                    .motor_position(
                        JointAxis::AngX,
                        setpoint[i] as Real,
                        servo.stiffness as Real,
                        servo.damping as Real,
                    )
                    .motor_max_force(JointAxis::AngX, servo.max_torque as Real);
                if joint.lower.is_finite() && joint.upper.is_finite() {
                    builder =
                        builder.limits(JointAxis::AngX, [joint.lower as Real, joint.upper as Real]);
                }
                dof.push(Some(next_dof));
                next_dof += 1;
                builder.build()
            }
        };
        let handle = world
            .multibody_joints
            .insert(parent, child, data, true)
            .expect("a serial chain never closes a loop");
        handles.push(handle);
        parent = child;
    }
    if let Some((mb, _)) = world.multibody_joints.get_mut(handles[0]) {
        let damping: Vec<Real> = (0..n)
            .filter(|&i| locked[i].is_none())
            .map(|i| params.servos[i].joint_damping as Real)
            .collect();
        let root = root_coordinates(mb.ndofs(), &dof);
        for (v, d) in mb.damping_mut().iter_mut().skip(root).zip(damping) {
            *v = d;
        }
    }
    (world, handles, dof)
}

/// How many of a multibody's generalized coordinates belong to its root, ahead of the joints'
/// (`joints`: each actuated joint's coordinate among the free ones). rapier builds a multibody
/// with a free (six-coordinate) root and fixes it only at the first step, so until then the
/// joints' coordinates start at 6, after it at 0.
fn root_coordinates(ndofs: usize, joints: &[Option<usize>]) -> usize {
    ndofs - joints.iter().flatten().count()
}

impl ArmSim {
    /// Builds the multibody of `robot` (see the crate docs). The arm starts at rest at `q0` with
    /// the set-points at `q0`.
    ///
    /// # Panics
    /// If `params` or `q0` do not have one entry per actuated joint.
    pub fn new(robot: &RobotModel, params: &SimParams, q0: &[f64]) -> Self {
        let n = robot.dof();
        assert_eq!(params.servos.len(), n, "one servo per actuated joint");
        assert_eq!(
            params.mass_scale.len(),
            n,
            "one mass factor per actuated joint"
        );
        assert_eq!(q0.len(), n, "one initial angle per actuated joint");
        let locked = vec![None; n];
        let (world, handles, dof) = build_world(robot, params, &locked, q0);
        let delay_steps = params
            .servos
            .iter()
            .map(|s| (s.delay_s / params.dt).round() as usize)
            .collect();
        let mut sim = Self {
            robot: robot.clone(),
            params: params.clone(),
            world,
            handles,
            dof,
            servo: ServoMemory {
                setpoint: q0.to_vec(),
                hold: vec![None; n],
                pending: vec![VecDeque::new(); n],
            },
            delay_steps,
            locked,
        };
        sim.set_state(&JointState {
            q: q0.to_vec(),
            qd: vec![0.0; n],
        });
        sim
    }

    /// Number of actuated joints.
    pub fn dof(&self) -> usize {
        self.handles.len()
    }

    /// Sample time (s).
    pub fn dt(&self) -> f64 {
        self.params.dt
    }

    /// The current joint state.
    pub fn state(&self) -> JointState {
        let n = self.dof();
        let mut q = Vec::with_capacity(n);
        let mut qd = Vec::with_capacity(n);
        for i in 0..n {
            match self.locked[i] {
                Some(angle) => {
                    q.push(angle);
                    qd.push(0.0);
                }
                None => {
                    let (mb, link) = self.joint_link(i);
                    q.push(link.joint.coords()[ANG_X] as f64);
                    qd.push(mb.joint_velocity(link)[0] as f64);
                }
            }
        }
        JointState { q, qd }
    }

    /// The multibody and link of actuated joint `i`.
    fn joint_link(&self, i: usize) -> (&Multibody, &MultibodyLink) {
        let (mb, id) = self
            .world
            .multibody_joints
            .get(self.handles[i])
            .expect("arm joint");
        (mb, mb.link(id).expect("arm link"))
    }

    /// The current joint angles (rad).
    pub fn positions(&self) -> Vec<f64> {
        self.state().q
    }

    /// Overwrites the joint state (positions, velocities; locked joints keep their lock angle)
    /// and resets the servos to rest there: set-points at the new positions, no deadband hold,
    /// the commands in transit equal to the new positions. Link poses are updated at once.
    pub fn set_state(&mut self, state: &JointState) {
        let current = self.state();
        let Some((mb, _)) = self.world.multibody_joints.get_mut(self.handles[0]) else {
            return;
        };
        // Back to zero, then to the new angles: `c + (−c)` and `0 + q` are exact in floating
        // point, so the angles set are exactly `q` whatever the twin ran before (a single
        // displacement `q − c` would round differently after different histories).
        let ndofs = mb.ndofs();
        let root = root_coordinates(ndofs, &self.dof);
        let mut disp: Vec<Real> = vec![0.0; ndofs];
        for (i, d) in self.dof.iter().enumerate() {
            if let Some(d) = *d {
                disp[root + d] = -(current.q[i] as Real);
            }
        }
        mb.apply_displacements(&disp);
        for (i, d) in self.dof.iter().enumerate() {
            if let Some(d) = *d {
                disp[root + d] = state.q[i] as Real;
            }
        }
        mb.apply_displacements(&disp);
        {
            let mut v = mb.generalized_velocity_mut();
            for (i, d) in self.dof.iter().enumerate() {
                if let Some(d) = *d {
                    v[root + d] = state.qd[i] as Real;
                }
            }
        }
        mb.forward_kinematics(&self.world.bodies, false);
        mb.update_rigid_bodies(&mut self.world.bodies, true);
        for i in 0..self.servo.setpoint.len() {
            let at = self.locked[i].unwrap_or(state.q[i]);
            self.servo.setpoint[i] = at;
            self.servo.hold[i] = None;
            self.servo.pending[i].clear();
            self.servo.pending[i].extend(std::iter::repeat_n(at, self.delay_steps[i]));
        }
    }

    /// Rebuilds the world for a new set of locked joints, carrying the state and set-points over.
    fn rebuild(&mut self, locked: Vec<Option<f64>>) {
        let mut state = self.state();
        for (i, l) in locked.iter().enumerate() {
            if let Some(angle) = *l {
                state.q[i] = angle;
                state.qd[i] = 0.0;
            }
        }
        let servo = self.servo.clone();
        let (world, handles, dof) =
            build_world(&self.robot, &self.params, &locked, &servo.setpoint);
        self.world = world;
        self.handles = handles;
        self.dof = dof;
        self.locked = locked;
        self.set_state(&state);
        self.servo = servo;
    }

    /// Locks joint `i` at angle `q`: a physically stuck (jammed) motor. The joint becomes a rigid
    /// connection at that angle and stops at once; the rest of the arm feels the lock.
    pub fn lock_joint(&mut self, i: usize, q: f64) {
        let mut locked = self.locked.clone();
        locked[i] = Some(q);
        self.rebuild(locked);
    }

    /// Releases a locked joint: it moves again under its servo, from rest at the lock angle.
    pub fn unlock_joint(&mut self, i: usize) {
        let mut locked = self.locked.clone();
        let angle = locked[i].take();
        self.rebuild(locked);
        if let Some(angle) = angle {
            self.servo.setpoint[i] = angle;
            self.servo.hold[i] = None;
        }
    }

    /// The servo set-points (rad): the rate-limited commands the PD laws act on (part of
    /// [`ArmSim::servo_memory`]).
    pub fn setpoints(&self) -> &[f64] {
        &self.servo.setpoint
    }

    /// Overwrites the servo set-points (after [`ArmSim::set_state`], which resets them), leaving
    /// the deadband holds and the commands in transit as they are; with a delay or a deadband,
    /// [`ArmSim::set_servo_memory`] restores the whole servo state.
    pub fn set_setpoints(&mut self, setpoints: &[f64]) {
        self.servo.setpoint.copy_from_slice(setpoints);
    }

    /// The servos' whole memory: set-points, deadband holds, commands in transit. With
    /// [`ArmSim::state`] it is the whole state of the twin.
    pub fn servo_memory(&self) -> &ServoMemory {
        &self.servo
    }

    /// Overwrites the servos' memory (after [`ArmSim::set_state`], which resets it).
    ///
    /// # Panics
    /// If `memory` does not have one entry per actuated joint, or a joint's commands in transit
    /// are not as many as its delay in samples.
    pub fn set_servo_memory(&mut self, memory: &ServoMemory) {
        assert_eq!(memory.setpoint.len(), self.dof(), "one set-point per joint");
        assert_eq!(memory.hold.len(), self.dof(), "one hold per joint");
        assert_eq!(memory.pending.len(), self.dof(), "one queue per joint");
        for (p, &d) in memory.pending.iter().zip(&self.delay_steps) {
            assert_eq!(p.len(), d, "one command in transit per sample of delay");
        }
        self.servo.clone_from(memory);
    }

    /// Whether joint `i` is locked, and at which angle.
    pub fn locked(&self, i: usize) -> Option<f64> {
        self.locked[i]
    }

    /// Applies one command per joint (rad) for one sample time and advances the physics.
    ///
    /// A command reaches its servo after the servo's transport delay. Each servo's set-point
    /// moves towards the command that has arrived at most `max_speed · dt` per sample; the PD law
    /// acts on the set-point, limited to the torque bound — or, with a deadband, on the angle
    /// the servo holds (see [`ServoConfig::deadband_deg`]).
    ///
    /// # Panics
    /// If `command` does not have one entry per actuated joint.
    pub fn step(&mut self, command: &[f64]) {
        assert_eq!(command.len(), self.dof(), "one command per actuated joint");
        for (i, &sent) in command.iter().enumerate() {
            let command = if self.delay_steps[i] == 0 {
                sent
            } else {
                let pending = &mut self.servo.pending[i];
                pending.push_back(sent);
                pending
                    .pop_front()
                    .expect("one command per sample of delay")
            };
            if self.locked[i].is_some() {
                continue;
            }
            let servo = &self.params.servos[i];
            let max = servo.max_speed * self.params.dt;
            let previous = self.servo.setpoint[i];
            let setpoint = previous + (command - previous).clamp(-max, max);
            self.servo.setpoint[i] = setpoint;
            let target = if servo.deadband_deg > 0.0 {
                let band = servo.deadband_deg.to_radians();
                match self.servo.hold[i] {
                    Some(held) if (setpoint - held).abs() <= band => held,
                    _ => {
                        let at_rest = (setpoint - previous).abs() <= SETPOINT_REST;
                        // Motor targets do not move the joints: this is the angle at the start
                        // of the step.
                        let q = self.joint_link(i).1.joint.coords()[ANG_X] as f64;
                        if at_rest && (setpoint - q).abs() <= band {
                            self.servo.hold[i] = Some(q);
                            q
                        } else {
                            self.servo.hold[i] = None;
                            setpoint
                        }
                    }
                }
            } else {
                setpoint
            };
            let (mb, id) = self
                .world
                .multibody_joints
                .get_mut(self.handles[i])
                .expect("arm joint");
            mb.link_mut(id)
                .expect("arm link")
                .joint
                .data
                .set_motor_position(
                    JointAxis::AngX,
                    target as Real,
                    servo.stiffness as Real,
                    servo.damping as Real,
                );
        }
        self.world.step();
    }

    /// World pose of each moving body (for checking forward kinematics).
    pub fn body_poses(&self) -> Vec<Isometry3<f64>> {
        self.handles
            .iter()
            .map(|&h| {
                let (mb, id) = self.world.multibody_joints.get(h).expect("arm joint");
                let rb = &self.world.bodies[mb.link(id).expect("arm link").rigid_body_handle()];
                let p = rb.position();
                let t = p.translation;
                let r = p.rotation;
                Isometry3::from_parts(
                    nalgebra::Translation3::new(t.x as f64, t.y as f64, t.z as f64),
                    nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                        r.w as f64, r.x as f64, r.y as f64, r.z as f64,
                    )),
                )
            })
            .collect()
    }
}
