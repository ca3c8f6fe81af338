//! Fuzzing the URDF reader (urdf-rs, then our validation) from the shipped ArmPi URDF and a
//! small generated two-joint arm: lines deleted, duplicated and swapped, numbers made huge,
//! negative, NaN or empty, elements inserted, deep nesting, truncation, flipped bits.
//!
//! Every case must load, or fail with an error naming the file; never panic or hang, and a
//! model that loads must give finite forward kinematics. The short run is part of `cargo test`;
//! `TWINFAULT_FUZZ_SECONDS=600 cargo test --release -p twinfault-robot --test fuzz_urdf --
//! --nocapture --test-threads=1` is the long run (docs/RELIABILITY.md).

use std::path::Path;

use proptest::prelude::*;
use twinfault_fuzz::{Format, Mutation, Verdict, apply, mutations, run, verdict};
use twinfault_robot::{ChainSpec, RobotModel};

const ARMPI: &str = include_str!("../../../robots/armpi_fpv/armpi_fpv.urdf");

/// Two revolute joints, one fixed tool frame: the smallest arm our validation accepts.
const SMALL: &str = r#"<?xml version="1.0"?>
<robot name="small">
  <link name="base"/>
  <link name="upper">
    <inertial>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <mass value="0.2"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/>
    </inertial>
  </link>
  <link name="lower">
    <inertial>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="5e-5" ixy="0" ixz="0" iyy="5e-5" iyz="0" izz="5e-5"/>
    </inertial>
  </link>
  <link name="tool"/>
  <joint name="shoulder" type="revolute">
    <parent link="base"/>
    <child link="upper"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0" upper="2.0" effort="1.0" velocity="1.0"/>
  </joint>
  <joint name="elbow" type="revolute">
    <parent link="upper"/>
    <child link="lower"/>
    <origin xyz="0 0 0.1" rpy="0 1.5708 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="1.0" velocity="1.0"/>
  </joint>
  <joint name="tool_joint" type="fixed">
    <parent link="lower"/>
    <child link="tool"/>
    <origin xyz="0.08 0 0" rpy="0 0 0"/>
  </joint>
</robot>
"#;

const URDF: Format = Format {
    nest: ("", "<link name=\"n\">", "</link>"),
    snippets: &[
        "<link name=\"base\"/>",
        "<joint name=\"elbow\" type=\"fixed\"><parent link=\"base\"/><child link=\"tool\"/></joint>",
        "<joint name=\"j\" type=\"revolute\"><parent link=\"tool\"/><child link=\"base\"/></joint>",
        "<joint name=\"joint1\" type=\"continuous\"><parent link=\"nowhere\"/><child link=\"x\"/></joint>",
        "<gazebo><plugin name=\"p\" filename=\"x.so\"/></gazebo>",
        "<mass value=\"-1\"/>",
        "<inertia ixx=\"1e308\" iyy=\"1e308\" izz=\"1e308\" ixy=\"0\" ixz=\"0\" iyz=\"0\"/>",
        "<origin xyz=\"1e308 1e308 1e308\" rpy=\"NaN 0 0\"/>",
        "<axis xyz=\"0 0\"/>",
        "<!--",
        "<![CDATA[ <robot> ]]>",
        "&unknown;",
        "<!DOCTYPE r [<!ENTITY a \"aaaaaaaaaa\"><!ENTITY b \"&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;\">]>",
        "<robot name=\"second\"/>",
        "\"",
        "</robot>",
    ],
    columns: false,
};

fn armpi_spec() -> ChainSpec {
    ChainSpec {
        actuated: (1..=5).map(|j| format!("joint{j}")).collect(),
        end_effector: "gripper_base".into(),
    }
}

fn small_spec() -> ChainSpec {
    ChainSpec {
        actuated: vec!["shoulder".into(), "elbow".into()],
        end_effector: "tool".into(),
    }
}

/// Writes `bytes` as a URDF file, loads it through the public file API and judges the result.
fn load(bytes: &[u8], spec: &ChainSpec) -> Result<Verdict, TestCaseError> {
    let dir = tempfile::tempdir().map_err(|e| TestCaseError::fail(e.to_string()))?;
    let path = dir.path().join("robot.urdf");
    std::fs::write(&path, bytes).map_err(|e| TestCaseError::fail(e.to_string()))?;
    let result = RobotModel::from_urdf_file(&path, spec);
    if let Ok(model) = &result {
        let q = vec![0.3; model.dof()];
        let ee = model.end_effector(&q);
        prop_assert!(
            ee.iter().all(|v| v.is_finite()),
            "accepted, but forward kinematics gives {ee:?}"
        );
        for j in &model.joints {
            let b = &j.body;
            prop_assert!(
                b.mass.is_finite()
                    && b.com.iter().all(|v| v.is_finite())
                    && b.inertia.iter().all(|v| v.is_finite()),
                "accepted, but the body of `{}` has mass {}, com {:?}, inertia {:?}",
                j.name,
                b.mass,
                b.com,
                b.inertia
            );
        }
    }
    verdict(&result, &path)
}

#[test]
fn the_seeds_load() {
    for (text, spec) in [(ARMPI, armpi_spec()), (SMALL, small_spec())] {
        assert_eq!(
            load(text.as_bytes(), &spec).unwrap(),
            Verdict::Accepted,
            "a seed must be valid, or the fuzzing starts from broken files"
        );
    }
}

fn case() -> impl Strategy<Value = (bool, Vec<Mutation>)> {
    (any::<bool>(), mutations(URDF, 4))
}

#[test]
fn mutated_urdfs_load_or_name_the_file() {
    let report = run("urdf", 200, case(), |(armpi, edits)| {
        let (seed, spec) = if armpi {
            (ARMPI, armpi_spec())
        } else {
            (SMALL, small_spec())
        };
        load(&apply(seed.as_bytes(), URDF, &edits), &spec)
    });
    // The mutations must reach the validation, not only the XML parser: some cases are refused,
    // and some still load (a number that stays valid, a duplicated comment line).
    assert!(report.refused > 0 && report.accepted > 0, "{report:?}");
}

#[test]
fn a_missing_file_names_the_path() {
    let path = Path::new("/nonexistent/fuzz/robot.urdf");
    let result = RobotModel::from_urdf_file(path, &small_spec());
    assert_eq!(verdict(&result, path).unwrap(), Verdict::Refused);
}
