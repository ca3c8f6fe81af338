//! The two state-transition models of the bank, behind the filter crate's [`DynamicsModel`]:
//! the LSTM surrogate (plain-Rust step with exact Jacobians) and the rapier twin itself
//! (finite-difference Jacobians by re-simulating from perturbed joint states); and what each
//! reads of a trajectory ([`BankInput`]).

use nalgebra::DMatrix;
use twinfault_data::Trajectory;
use twinfault_filter::{DynamicsModel, TransitionRequest};
use twinfault_learn::{BatchScratch, LstmMemory, Real, StepRequest, StepScratch, SurrogateStep};
use twinfault_robot::RobotModel;
use twinfault_twin::{ArmSim, JointState, ServoMemory, SimParams, TwinConfig};

/// The surrogate as a filter model. State `[x, y, z, q_1..q_M]` (m, rad), input the M diagnosed
/// commands, measurement the end-effector position `[x, y, z]` (and, when
/// [`reading_joints`](Self::reading_joints), the joint readings `q_1..q_M` after it).
pub struct SurrogateModel<T: Real = f32> {
    step: SurrogateStep<T>,
    /// Whether the measurement includes the joint readings.
    joints: bool,
    scratch: StepScratch<T>,
    dx: Vec<f64>,
    du: Vec<f64>,
    batch: BatchScratch<T>,
    /// Row-major Jacobians of a batch, one pair per request.
    batch_jacobians: Vec<(Vec<f64>, Vec<f64>)>,
}

impl<T: Real> Clone for SurrogateModel<T> {
    fn clone(&self) -> Self {
        Self::new(self.step.clone()).reading_joints(self.joints)
    }
}

impl<T: Real> SurrogateModel<T> {
    /// Wraps a plain-Rust surrogate step.
    pub fn new(step: SurrogateStep<T>) -> Self {
        let (n, m) = (step.state_dim(), step.input_dim());
        Self {
            joints: false,
            scratch: step.scratch(),
            batch: step.batch_scratch(),
            step,
            dx: vec![0.0; n * n],
            du: vec![0.0; n * m],
            batch_jacobians: Vec::new(),
        }
    }

    /// The same model measuring the joint readings as well (`joints`), as the variant that
    /// reads them does: the measurement is then the whole state.
    pub fn reading_joints(mut self, joints: bool) -> Self {
        self.joints = joints;
        self
    }

    /// The wrapped step.
    pub fn step(&self) -> &SurrogateStep<T> {
        &self.step
    }
}

impl<T: Real> DynamicsModel for SurrogateModel<T> {
    type Memory = LstmMemory;

    fn state_dim(&self) -> usize {
        self.step.state_dim()
    }

    fn input_dim(&self) -> usize {
        self.step.input_dim()
    }

    fn measurement_dim(&self) -> usize {
        if self.joints {
            self.step.state_dim()
        } else {
            3
        }
    }

    fn initial_memory(&self) -> LstmMemory {
        self.step.initial_memory()
    }

    fn transition(
        &mut self,
        memory: &LstmMemory,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
    ) -> LstmMemory {
        let mut next = memory.clone();
        self.step
            .step_into(&mut next, &mut self.scratch, x, u, x_next, None, None);
        next
    }

    fn transition_jacobian(
        &mut self,
        memory: &LstmMemory,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
        dx: &mut DMatrix<f64>,
        du: Option<&mut DMatrix<f64>>,
    ) -> Option<LstmMemory> {
        let mut next = memory.clone();
        let want_du = du.is_some();
        self.step.step_into(
            &mut next,
            &mut self.scratch,
            x,
            u,
            x_next,
            Some(&mut self.dx),
            want_du.then_some(self.du.as_mut_slice()),
        );
        copy_row_major(&self.dx, dx);
        if let Some(du) = du {
            copy_row_major(&self.du, du);
        }
        Some(next)
    }

    fn transition_jacobian_batch(
        &mut self,
        requests: &mut [TransitionRequest<'_, LstmMemory>],
    ) -> bool {
        let (n, m) = (self.step.state_dim(), self.step.input_dim());
        if self.batch_jacobians.len() < requests.len() {
            self.batch_jacobians
                .resize(requests.len(), (vec![0.0; n * n], vec![0.0; n * m]));
        }
        for r in requests.iter_mut() {
            r.memory_next = Some(r.memory.clone());
        }
        let mut steps: Vec<StepRequest<'_>> = requests
            .iter_mut()
            .zip(&mut self.batch_jacobians)
            .map(|(r, (dx, du))| {
                let want_du = r.du.is_some();
                StepRequest {
                    memory: r.memory_next.as_mut().expect("set above"),
                    x: r.x,
                    u: r.u,
                    x_next: &mut *r.x_next,
                    dx: Some(dx.as_mut_slice()),
                    du: want_du.then_some(du.as_mut_slice()),
                }
            })
            .collect();
        self.step.step_batch(&mut steps, &mut self.batch);
        drop(steps);
        for (r, (dx, du)) in requests.iter_mut().zip(&self.batch_jacobians) {
            copy_row_major(dx, r.dx);
            if let Some(out) = r.du.as_deref_mut() {
                copy_row_major(du, out);
            }
        }
        true
    }

    fn measure(&self, x: &[f64], z: &mut [f64]) {
        z.copy_from_slice(&x[..z.len()]);
    }

    fn measure_jacobian(&self, _x: &[f64], h: &mut DMatrix<f64>) -> bool {
        h.fill(0.0);
        for i in 0..h.nrows() {
            h[(i, i)] = 1.0;
        }
        true
    }
}

/// Copies a row-major matrix (the surrogate step's layout) into `out`'s column-major storage.
fn copy_row_major(src: &[f64], out: &mut DMatrix<f64>) {
    let cols = out.ncols();
    for (i, row) in src.chunks_exact(cols).enumerate() {
        for (j, &v) in row.iter().enumerate() {
            out[(i, j)] = v;
        }
    }
}

/// The physics model's bound on a joint's speed, as a multiple of its servo's set-point speed
/// limit (the PD loop overshoots that limit a little; a state beyond twice it is unreachable).
const VELOCITY_BOUND_FACTOR: f64 = 2.0;

/// The rapier twin as a filter model: the "computationally expensive" multi-observer the paper
/// replaces. State `[q_1..q_M, q̇_1..q̇_M]` of the diagnosed joints (the others hold their
/// commands), input the M diagnosed commands, measurement the forward kinematics of `q`. Memory:
/// the servos' set-points, deadband holds and commands in transit (`None` at the start: the
/// servos start at rest where the joints are).
///
/// Not bit-pure, unlike [`SurrogateModel`]: rapier moves the joints to `x` by an `f32`
/// displacement from where the previous call left them, and its solver warm-starts from the
/// previous step, so the last bits of a transition depend on the calls before it: on the bank's
/// schedule (which observer steps when) and, with several threads, on which trajectories a
/// thread's model ran before. Its RMSEs can differ in the fourth significant digit between two
/// runs of the same experiment (its counts did not, in the runs we compared).
pub struct PhysicsModel {
    robot: RobotModel,
    params: SimParams,
    sim: ArmSim,
    m: usize,
    hold: Vec<f64>,
    state: JointState,
    command: Vec<f64>,
}

impl PhysicsModel {
    /// A nominal twin (no randomization) of `robot` with `diagnosed` motors.
    pub fn new(robot: &RobotModel, twin: &TwinConfig, diagnosed: usize) -> Self {
        let n = robot.dof();
        let params = SimParams::nominal(
            robot,
            &twin.servo,
            twin.dt,
            twin.solver_iterations,
            twin.gravity,
        );
        let mut hold = vec![twin.commands.undiagnosed_command; n];
        hold[..diagnosed].fill(0.0);
        Self {
            robot: robot.clone(),
            sim: ArmSim::new(robot, &params, &hold),
            params,
            m: diagnosed,
            hold: hold[diagnosed..].to_vec(),
            state: JointState {
                q: hold.clone(),
                qd: vec![0.0; n],
            },
            command: hold,
        }
    }
}

impl Clone for PhysicsModel {
    fn clone(&self) -> Self {
        // A rapier world is not `Clone`: build a fresh twin from the same parameters. The state
        // is set at every transition, so nothing else needs carrying over.
        let mut q0 = self.hold.clone();
        q0.splice(0..0, std::iter::repeat_n(0.0, self.m));
        Self {
            robot: self.robot.clone(),
            sim: ArmSim::new(&self.robot, &self.params, &q0),
            params: self.params.clone(),
            m: self.m,
            hold: self.hold.clone(),
            state: self.state.clone(),
            command: self.command.clone(),
        }
    }
}

impl DynamicsModel for PhysicsModel {
    type Memory = Option<ServoMemory>;

    fn state_dim(&self) -> usize {
        2 * self.m
    }

    fn input_dim(&self) -> usize {
        self.m
    }

    fn measurement_dim(&self) -> usize {
        3
    }

    fn initial_memory(&self) -> Self::Memory {
        None
    }

    fn transition(
        &mut self,
        memory: &Self::Memory,
        x: &[f64],
        u: &[f64],
        x_next: &mut [f64],
    ) -> Self::Memory {
        let m = self.m;
        // The filter's correction may move the state where the arm cannot be (past a joint
        // limit, faster than a servo can drive it); rapier's limit constraints then answer with
        // huge impulses and the estimate diverges. Project onto the reachable set first.
        for i in 0..m {
            let joint = &self.robot.joints[i];
            self.state.q[i] = x[i].clamp(joint.lower, joint.upper);
            let v = VELOCITY_BOUND_FACTOR * self.params.servos[i].max_speed;
            self.state.qd[i] = x[m + i].clamp(-v, v);
        }
        self.state.q[m..].copy_from_slice(&self.hold);
        self.state.qd[m..].fill(0.0);
        self.sim.set_state(&self.state);
        if let Some(servo) = memory {
            self.sim.set_servo_memory(servo);
        }
        self.command[..m].copy_from_slice(u);
        self.sim.step(&self.command);
        let s = self.sim.state();
        x_next[..m].copy_from_slice(&s.q[..m]);
        x_next[m..2 * m].copy_from_slice(&s.qd[..m]);
        Some(self.sim.servo_memory().clone())
    }

    fn measure(&self, x: &[f64], z: &mut [f64]) {
        let mut q = self.hold.clone();
        q.splice(0..0, x[..self.m].iter().copied());
        let p = self.robot.end_effector(&q);
        z.copy_from_slice(&[p.x, p.y, p.z]);
    }
}

/// How many joint readings a model's measurement carries after x, y, z: the surrogate
/// [`reading_joints`](SurrogateModel::reading_joints) measures its whole state
/// `[x, y, z, q_1..q_M]`, every other model the end effector alone.
pub(crate) fn measured_joints<M: DynamicsModel>(model: &M) -> usize {
    model.measurement_dim().saturating_sub(3)
}

/// What a bank needs from a trajectory: the initial state, and the inputs and measurements of
/// the steps after it.
pub trait BankInput {
    /// The state at step 0.
    fn initial_state(&self, tr: &Trajectory) -> Vec<f64>;
}

/// Initial state of the surrogate: the observed end-effector position and the commands as joint
/// angles (the arm is at rest on its first command).
#[derive(Debug, Clone, Copy)]
pub struct SurrogateInput {
    /// Diagnosed motors.
    pub diagnosed: usize,
}

impl BankInput for SurrogateInput {
    fn initial_state(&self, tr: &Trajectory) -> Vec<f64> {
        let mut x = tr.xyz[0].to_vec();
        x.extend_from_slice(&tr.cmd_at(0)[..self.diagnosed]);
        x
    }
}

/// Initial state of the physics twin: joints at rest on their first command.
#[derive(Debug, Clone, Copy)]
pub struct PhysicsInput {
    /// Diagnosed motors.
    pub diagnosed: usize,
}

impl BankInput for PhysicsInput {
    fn initial_state(&self, tr: &Trajectory) -> Vec<f64> {
        let mut x = tr.cmd_at(0)[..self.diagnosed].to_vec();
        x.extend(std::iter::repeat_n(0.0, self.diagnosed));
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use twinfault_learn::surrogate::data::{Moments, Normalization};
    use twinfault_learn::{Surrogate, SurrogateConfig};

    /// An untrained four-motor surrogate around unit statistics.
    fn model() -> SurrogateModel {
        let unit = |n: usize| Moments {
            mean: vec![0.0; n],
            sd: vec![1.0; n],
        };
        let norm = Normalization {
            diagnosed: 4,
            state: unit(7),
            command: unit(4),
            increment: unit(7),
            tracking: unit(4),
        };
        let surrogate = Surrogate::untrained(norm, &SurrogateConfig::default()).unwrap();
        SurrogateModel::new(surrogate.to_step::<f32>())
    }

    /// The paper's observation is the end effector; the variant that reads the joints measures
    /// the whole state `[x, y, z, q_1..q_4]`, with an identity Jacobian, and keeps doing so when
    /// cloned (each bank task clones the model).
    #[test]
    fn the_variant_reading_joints_measures_the_whole_state() {
        let x = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7];
        for (joints, p) in [(false, 3), (true, 7)] {
            let m = model().reading_joints(joints).clone();
            assert_eq!(m.measurement_dim(), p);
            let mut z = vec![f64::NAN; p];
            m.measure(&x, &mut z);
            assert_eq!(z, x[..p]);
            let mut h = DMatrix::from_element(p, 7, 9.0);
            assert!(m.measure_jacobian(&x, &mut h));
            assert_eq!(h, DMatrix::identity(p, 7));
            // What the bank's samples read after x, y, z follows the measurement.
            assert_eq!(measured_joints(&m), p - 3);
        }
    }
}
