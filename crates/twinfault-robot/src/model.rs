//! A URDF reduced to what the twin and the filters need: a serial chain of actuated revolute
//! joints, one rigid composite body per joint, and the end-effector frame.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Translation3, Unit, UnitQuaternion, Vector3};
use sha2::{Digest, Sha256};

use crate::error::RobotError;
use crate::xml_depth::{MAX_DEPTH, too_deep_at};

/// The largest URDF file read (bytes); the ArmPi's is 20 kB.
const MAX_URDF_BYTES: u64 = 64 << 20;
/// The largest origin offset accepted (m): far beyond any arm, far below where sums overflow.
const MAX_OFFSET_M: f64 = 1e3;
/// The largest link mass accepted (kg).
const MAX_MASS_KG: f64 = 1e6;
/// The largest inertia component accepted (kg·m²).
const MAX_INERTIA: f64 = 1e6;

/// Which joints of a URDF are actuated and which link is the end-effector.
///
/// This comes from the experiment configuration; the URDF itself does not say which joints carry
/// motors.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainSpec {
    /// Actuated revolute joints, listed from the root outwards.
    pub actuated: Vec<String>,
    /// The link whose origin is the end-effector point.
    pub end_effector: String,
}

/// Mass properties of one rigid body, expressed in the body's own frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Body {
    /// The URDF links merged into this body (rigidly attached, or attached through locked joints).
    pub links: Vec<String>,
    /// Total mass (kg).
    pub mass: f64,
    /// Centre of mass in the body frame (m).
    pub com: Vector3<f64>,
    /// Inertia tensor about the centre of mass, axes of the body frame (kg·m²).
    pub inertia: Matrix3<f64>,
}

/// One actuated revolute joint of the chain and the body it moves.
#[derive(Debug, Clone, PartialEq)]
pub struct ActuatedJoint {
    /// The URDF joint name.
    pub name: String,
    /// Pose of the joint frame in the parent body's frame, at zero joint angle.
    pub origin: Isometry3<f64>,
    /// Rotation axis in the joint frame (unit length).
    pub axis: Unit<Vector3<f64>>,
    /// Lower position limit (rad); `-inf` for a continuous joint.
    pub lower: f64,
    /// Upper position limit (rad); `+inf` for a continuous joint.
    pub upper: f64,
    /// The URDF's velocity limit (rad/s); informative only, the twin's servo config decides.
    pub velocity_limit: f64,
    /// The body this joint moves. Its frame is the joint frame.
    pub body: Body,
}

/// A validated serial-chain robot.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotModel {
    /// The URDF's robot name.
    pub name: String,
    /// Where the URDF came from (`<string>` for in-memory documents).
    pub source: PathBuf,
    /// SHA-256 of the URDF bytes, lowercase hex.
    pub urdf_sha256: String,
    /// The fixed root body (may be massless).
    pub root: Body,
    /// The actuated joints from the root outwards.
    pub joints: Vec<ActuatedJoint>,
    /// Index of the body that carries the end-effector: 0 is the root, `i` is `joints[i - 1].body`.
    pub end_effector_body: usize,
    /// Pose of the end-effector frame in that body's frame.
    pub end_effector_offset: Isometry3<f64>,
    /// The end-effector link name.
    pub end_effector_link: String,
}

impl RobotModel {
    /// Reads and validates a URDF file.
    pub fn from_urdf_file(path: impl AsRef<Path>, spec: &ChainSpec) -> Result<Self, RobotError> {
        let path = path.as_ref();
        let io = |source| RobotError::Io {
            path: path.to_path_buf(),
            source,
        };
        // A configuration can name any path: a device such as /dev/zero never ends, so only
        // a regular file of sane size is read (found by tests/fuzz_config.rs).
        let meta = std::fs::metadata(path).map_err(io)?;
        if !meta.is_file() || meta.len() > MAX_URDF_BYTES {
            return Err(RobotError::NotAUrdfFile {
                path: path.to_path_buf(),
                problem: if meta.is_file() {
                    format!(
                        "{} bytes, more than the {MAX_URDF_BYTES} a URDF may have",
                        meta.len()
                    )
                } else {
                    "not a regular file".into()
                },
            });
        }
        let mut text = String::new();
        std::io::Read::read_to_string(
            &mut std::io::Read::take(std::fs::File::open(path).map_err(io)?, MAX_URDF_BYTES),
            &mut text,
        )
        .map_err(io)?;
        Self::from_urdf_str(&text, path, spec)
    }

    /// Validates a URDF given as text; `source` is only used in error messages and the manifest.
    pub fn from_urdf_str(text: &str, source: &Path, spec: &ChainSpec) -> Result<Self, RobotError> {
        if let Some(line) = too_deep_at(text, MAX_DEPTH) {
            return Err(RobotError::TooDeep {
                path: source.to_path_buf(),
                line,
                limit: MAX_DEPTH,
            });
        }
        let urdf = urdf_rs::read_from_string(text).map_err(|e| RobotError::Parse {
            path: source.to_path_buf(),
            source: e,
        })?;
        let sha = Sha256::digest(text.as_bytes());
        let urdf_sha256 = sha.iter().map(|b| format!("{b:02x}")).collect();
        Builder {
            path: source,
            urdf: &urdf,
        }
        .build(spec, urdf_sha256)
    }

    /// Number of actuated joints.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// The actuated joint names, root first.
    pub fn joint_names(&self) -> Vec<&str> {
        self.joints.iter().map(|j| j.name.as_str()).collect()
    }

    /// Poses of every body frame in the world (root) frame: element 0 is the root (identity),
    /// element `i` is the body moved by `joints[i - 1]`.
    ///
    /// # Panics
    /// If `q.len() != self.dof()` (a programming error, not a data error).
    pub fn body_poses(&self, q: &[f64]) -> Vec<Isometry3<f64>> {
        assert_eq!(q.len(), self.dof(), "one joint angle per actuated joint");
        let mut poses = Vec::with_capacity(self.dof() + 1);
        let mut pose = Isometry3::identity();
        poses.push(pose);
        for (joint, &angle) in self.joints.iter().zip(q) {
            pose = pose * joint.origin * rotation(&joint.axis, angle);
            poses.push(pose);
        }
        poses
    }

    /// End-effector position (m) in the root frame for the joint angles `q` (rad): the product of
    /// the joint transforms along the chain.
    ///
    /// # Panics
    /// If `q.len() != self.dof()`.
    pub fn end_effector(&self, q: &[f64]) -> Vector3<f64> {
        assert_eq!(q.len(), self.dof(), "one joint angle per actuated joint");
        let mut pose = Isometry3::identity();
        for (joint, &angle) in self.joints.iter().zip(q).take(self.end_effector_body) {
            pose = pose * joint.origin * rotation(&joint.axis, angle);
        }
        (pose * self.end_effector_offset).translation.vector
    }

    /// The torque (N·m) that gravity exerts about each actuated joint's axis in the pose `q`
    /// (rad), the arm at rest: `τ_j = a_j · Σ_{b ≥ j} (c_b − o_j) × m_b g`, with `a_j` and `o_j`
    /// joint `j`'s axis and origin and `c_b` the centre of mass of every body it carries, all
    /// in the root frame; `gravity` is the acceleration vector in the root frame (m/s²).
    /// A servo of stiffness `k` holding the pose ends `τ_j / k` past its set-point, positive in
    /// the sense of the joint's axis.
    ///
    /// # Panics
    /// If `q.len() != self.dof()`.
    pub fn gravity_torques(&self, q: &[f64], gravity: &Vector3<f64>) -> Vec<f64> {
        let poses = self.body_poses(q);
        let weights: Vec<(Vector3<f64>, Vector3<f64>)> = (1..poses.len())
            .map(|b| {
                let body = self.body(b);
                (
                    (poses[b] * nalgebra::Point3::from(body.com)).coords,
                    body.mass * gravity,
                )
            })
            .collect();
        (0..self.dof())
            .map(|j| {
                let frame = &poses[j + 1];
                let axis = frame.rotation * self.joints[j].axis.into_inner();
                let origin = frame.translation.vector;
                weights[j..]
                    .iter()
                    .map(|(c, w)| axis.dot(&(c - origin).cross(w)))
                    .sum()
            })
            .collect()
    }

    /// Body `index`: 0 is the root, `i` is the body moved by `joints[i - 1]`.
    pub fn body(&self, index: usize) -> &Body {
        if index == 0 {
            &self.root
        } else {
            &self.joints[index - 1].body
        }
    }
}

fn rotation(axis: &Unit<Vector3<f64>>, angle: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(axis, angle),
    )
}

fn pose(p: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = p.xyz.0;
    let [r, pi, yaw] = p.rpy.0;
    // URDF: R = Rz(yaw) Ry(pitch) Rx(roll), which is nalgebra's euler-angle convention.
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, pi, yaw),
    )
}

struct Builder<'a> {
    path: &'a Path,
    urdf: &'a urdf_rs::Robot,
}

impl Builder<'_> {
    fn bad(
        &self,
        element: &'static str,
        owner: &str,
        field: &'static str,
        value: f64,
        expected: &'static str,
    ) -> RobotError {
        RobotError::BadValue {
            path: self.path.to_path_buf(),
            element,
            owner: owner.to_string(),
            field,
            value,
            expected,
        }
    }

    fn check_pose(&self, p: &urdf_rs::Pose, owner: &str) -> Result<(), RobotError> {
        const XYZ: [&str; 3] = ["xyz[0]", "xyz[1]", "xyz[2]"];
        const RPY: [&str; 3] = ["rpy[0]", "rpy[1]", "rpy[2]"];
        for (v, f) in p.xyz.0.iter().zip(XYZ).chain(p.rpy.0.iter().zip(RPY)) {
            if !v.is_finite() {
                return Err(self.bad("origin", owner, f, *v, "a finite number"));
            }
        }
        // Finite is not enough: offsets near f64::MAX overflow to infinity once composed
        // (found by tests/fuzz_urdf.rs). No arm is a kilometre long.
        for (v, f) in p.xyz.0.iter().zip(XYZ) {
            if v.abs() > MAX_OFFSET_M {
                return Err(self.bad("origin", owner, f, *v, "an offset within ±1000 m"));
            }
        }
        Ok(())
    }

    fn check_inertial(&self, link: &urdf_rs::Link) -> Result<(), RobotError> {
        let inertial = &link.inertial;
        let m = inertial.mass.value;
        if !(m.is_finite() && (0.0..=MAX_MASS_KG).contains(&m)) {
            return Err(self.bad(
                "inertial",
                &link.name,
                "mass",
                m,
                "a finite mass >= 0 kg and at most 1e6 kg",
            ));
        }
        let i = &inertial.inertia;
        for (v, f) in [
            (i.ixx, "ixx"),
            (i.iyy, "iyy"),
            (i.izz, "izz"),
            (i.ixy, "ixy"),
            (i.ixz, "ixz"),
            (i.iyz, "iyz"),
        ] {
            if !(v.is_finite() && v.abs() <= MAX_INERTIA) {
                return Err(self.bad(
                    "inertial",
                    &link.name,
                    f,
                    v,
                    "a finite number within ±1e6 kg·m²",
                ));
            }
        }
        for (v, f) in [(i.ixx, "ixx"), (i.iyy, "iyy"), (i.izz, "izz")] {
            if v < 0.0 {
                return Err(self.bad(
                    "inertial",
                    &link.name,
                    f,
                    v,
                    "a non-negative principal moment (kg·m²)",
                ));
            }
        }
        let tensor = inertia_matrix(i);
        let eig = tensor.symmetric_eigenvalues();
        let scale = eig.amax().max(f64::MIN_POSITIVE);
        if eig.min() < -1e-9 * scale {
            return Err(self.bad(
                "inertial",
                &link.name,
                "inertia",
                eig.min(),
                "a positive semi-definite tensor (smallest eigenvalue >= 0)",
            ));
        }
        self.check_pose(&inertial.origin, &link.name)
    }

    fn build(self, spec: &ChainSpec, urdf_sha256: String) -> Result<RobotModel, RobotError> {
        let path = self.path.to_path_buf();
        let urdf = self.urdf;
        if spec.actuated.is_empty() {
            return Err(RobotError::NoActuatedJoints { path });
        }

        let mut link_index = HashMap::new();
        for (i, link) in urdf.links.iter().enumerate() {
            if link_index.insert(link.name.as_str(), i).is_some() {
                return Err(RobotError::DuplicateName {
                    path,
                    element: "link",
                    name: link.name.clone(),
                });
            }
            self.check_inertial(link)?;
        }
        let mut joint_index = HashMap::new();
        let mut parent_joint: Vec<Option<usize>> = vec![None; urdf.links.len()];
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); urdf.links.len()];
        for (j, joint) in urdf.joints.iter().enumerate() {
            if joint_index.insert(joint.name.as_str(), j).is_some() {
                return Err(RobotError::DuplicateName {
                    path,
                    element: "joint",
                    name: joint.name.clone(),
                });
            }
            let find = |role: &'static str, name: &str| {
                link_index
                    .get(name)
                    .copied()
                    .ok_or_else(|| RobotError::MissingLink {
                        path: path.clone(),
                        joint: joint.name.clone(),
                        role,
                        link: name.to_string(),
                    })
            };
            let parent = find("parent", &joint.parent.link)?;
            let child = find("child", &joint.child.link)?;
            if let Some(other) = parent_joint[child] {
                return Err(RobotError::NotATree {
                    path,
                    detail: format!(
                        "link `{}` is the child of both joint `{}` and joint `{}`",
                        joint.child.link, urdf.joints[other].name, joint.name
                    ),
                });
            }
            parent_joint[child] = Some(j);
            children[parent].push(j);
            self.check_pose(&joint.origin, &joint.name)?;
        }
        let roots: Vec<usize> = (0..urdf.links.len())
            .filter(|&l| parent_joint[l].is_none())
            .collect();
        let root = match roots.as_slice() {
            [r] => *r,
            [] => {
                return Err(RobotError::NotATree {
                    path,
                    detail: "every link has a parent joint, so the joints form a loop".into(),
                });
            }
            many => {
                let names: Vec<&str> = many.iter().map(|&l| urdf.links[l].name.as_str()).collect();
                return Err(RobotError::NotATree {
                    path,
                    detail: format!(
                        "several links have no parent joint ({}); expected exactly one root",
                        names.join(", ")
                    ),
                });
            }
        };
        // Depth-first order from the root; a link not reached is on a loop.
        let mut order = Vec::with_capacity(urdf.links.len());
        let mut stack = vec![root];
        while let Some(l) = stack.pop() {
            order.push(l);
            for &j in children[l].iter().rev() {
                stack.push(link_index[urdf.joints[j].child.link.as_str()]);
            }
        }
        if order.len() != urdf.links.len() {
            let mut seen = vec![false; urdf.links.len()];
            for &l in &order {
                seen[l] = true;
            }
            let lost: Vec<&str> = (0..urdf.links.len())
                .filter(|&l| !seen[l])
                .map(|l| urdf.links[l].name.as_str())
                .collect();
            return Err(RobotError::NotATree {
                path,
                detail: format!(
                    "links {} are not reachable from the root `{}`: their joints form a loop",
                    lost.join(", "),
                    urdf.links[root].name
                ),
            });
        }

        // Actuated joints: they exist, they are revolute, they lie on the root->end-effector chain
        // and are listed in chain order.
        let ee =
            *link_index
                .get(spec.end_effector.as_str())
                .ok_or_else(|| RobotError::UnknownLink {
                    path: path.clone(),
                    link: spec.end_effector.clone(),
                })?;
        let mut chain = Vec::new(); // joints from the root to the end-effector
        let mut l = ee;
        while let Some(j) = parent_joint[l] {
            chain.push(j);
            l = link_index[urdf.joints[j].parent.link.as_str()];
        }
        chain.reverse();
        let mut actuated_joints = Vec::with_capacity(spec.actuated.len());
        let mut last_pos: Option<(usize, &str)> = None;
        for name in &spec.actuated {
            let &j = joint_index
                .get(name.as_str())
                .ok_or_else(|| RobotError::UnknownJoint {
                    path: path.clone(),
                    joint: name.clone(),
                    available: describe_names(urdf.joints.iter().map(|j| j.name.as_str())),
                })?;
            let joint = &urdf.joints[j];
            if !matches!(
                joint.joint_type,
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous
            ) {
                return Err(RobotError::NotRevolute {
                    path,
                    joint: name.clone(),
                    kind: format!("{:?}", joint.joint_type).to_lowercase(),
                });
            }
            let pos = chain
                .iter()
                .position(|&c| c == j)
                .ok_or_else(|| RobotError::OffChain {
                    path: path.clone(),
                    joint: name.clone(),
                    root: urdf.links[root].name.clone(),
                    end_effector: spec.end_effector.clone(),
                })?;
            if let Some((prev, prev_name)) = last_pos
                && pos <= prev
            {
                return Err(RobotError::ChainOrder {
                    path,
                    joint: name.clone(),
                    previous: prev_name.to_string(),
                });
            }
            last_pos = Some((pos, name.as_str()));
            actuated_joints.push(j);
        }

        // Assign every link to a body and express its frame in that body's frame. Joints that are
        // not actuated (fixed ones, the gripper linkage, unactuated revolute joints) are locked at 0.
        let mut body_of = vec![0usize; urdf.links.len()];
        let mut in_body = vec![Isometry3::identity(); urdf.links.len()];
        let mut joint_origin = vec![Isometry3::identity(); actuated_joints.len()];
        for &l in &order[1..] {
            let j = parent_joint[l].expect("non-root links have a parent joint");
            let joint = &urdf.joints[j];
            let parent = link_index[joint.parent.link.as_str()];
            let origin = in_body[parent] * pose(&joint.origin);
            if let Some(k) = actuated_joints.iter().position(|&a| a == j) {
                body_of[l] = k + 1;
                in_body[l] = Isometry3::identity();
                joint_origin[k] = origin;
            } else {
                body_of[l] = body_of[parent];
                in_body[l] = origin;
            }
        }

        let mut bodies: Vec<Vec<usize>> = vec![Vec::new(); actuated_joints.len() + 1];
        for &l in &order {
            bodies[body_of[l]].push(l);
        }
        let composite = |links: &[usize]| composite_body(urdf, links, &in_body);
        let root_body = composite(&bodies[0]);
        let mut joints = Vec::with_capacity(actuated_joints.len());
        for (k, &j) in actuated_joints.iter().enumerate() {
            let joint = &urdf.joints[j];
            let body = composite(&bodies[k + 1]);
            if body.mass <= 0.0 {
                return Err(RobotError::MasslessBody {
                    path,
                    joint: joint.name.clone(),
                });
            }
            let axis = Vector3::from(joint.axis.xyz.0);
            for (i, v) in axis.iter().enumerate() {
                if !v.is_finite() {
                    let field = ["xyz[0]", "xyz[1]", "xyz[2]"][i];
                    return Err(self.bad("axis", &joint.name, field, *v, "a finite number"));
                }
            }
            let norm = axis.norm();
            if norm < 1e-9 {
                return Err(self.bad("axis", &joint.name, "|xyz|", norm, "a non-zero axis"));
            }
            let (lower, upper) = match joint.joint_type {
                urdf_rs::JointType::Continuous => (f64::NEG_INFINITY, f64::INFINITY),
                _ => {
                    let (lo, hi) = (joint.limit.lower, joint.limit.upper);
                    if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                        return Err(self.bad(
                            "limit",
                            &joint.name,
                            "upper",
                            hi,
                            "finite limits with lower < upper",
                        ));
                    }
                    (lo, hi)
                }
            };
            joints.push(ActuatedJoint {
                name: joint.name.clone(),
                origin: joint_origin[k],
                axis: Unit::new_normalize(axis),
                lower,
                upper,
                velocity_limit: joint.limit.velocity,
                body,
            });
        }

        Ok(RobotModel {
            name: urdf.name.clone(),
            source: self.path.to_path_buf(),
            urdf_sha256,
            root: root_body,
            joints,
            end_effector_body: body_of[ee],
            end_effector_offset: in_body[ee],
            end_effector_link: spec.end_effector.clone(),
        })
    }
}

fn describe_names<'a>(names: impl Iterator<Item = &'a str>) -> String {
    let names: Vec<&str> = names.collect();
    if names.is_empty() {
        "no joints".to_string()
    } else {
        format!("joints {}", names.join(", "))
    }
}

fn inertia_matrix(i: &urdf_rs::Inertia) -> Matrix3<f64> {
    Matrix3::new(
        i.ixx, i.ixy, i.ixz, //
        i.ixy, i.iyy, i.iyz, //
        i.ixz, i.iyz, i.izz,
    )
}

/// Merges the inertials of `links` (frames given in the body frame by `in_body`) into one body:
/// total mass, combined centre of mass, and the inertia about it by the parallel-axis theorem.
fn composite_body(urdf: &urdf_rs::Robot, links: &[usize], in_body: &[Isometry3<f64>]) -> Body {
    let mut mass = 0.0;
    let mut first_moment = Vector3::zeros();
    let mut parts = Vec::with_capacity(links.len());
    for &l in links {
        let inertial = &urdf.links[l].inertial;
        let m = inertial.mass.value;
        let frame = in_body[l] * pose(&inertial.origin);
        let rot = frame.rotation.to_rotation_matrix();
        let tensor = rot.matrix() * inertia_matrix(&inertial.inertia) * rot.matrix().transpose();
        let c = frame.translation.vector;
        mass += m;
        first_moment += m * c;
        parts.push((m, c, tensor));
    }
    let com = if mass > 0.0 {
        first_moment / mass
    } else {
        Vector3::zeros()
    };
    let mut inertia = Matrix3::zeros();
    for (m, c, tensor) in parts {
        let d = c - com;
        inertia += tensor + m * (Matrix3::identity() * d.norm_squared() - d * d.transpose());
    }
    Body {
        links: links.iter().map(|&l| urdf.links[l].name.clone()).collect(),
        mass,
        com,
        inertia: 0.5 * (inertia + inertia.transpose()),
    }
}
