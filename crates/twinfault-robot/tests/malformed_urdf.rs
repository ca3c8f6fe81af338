//! A corpus of malformed URDFs: each one is an error that names the file, the element at fault
//! and what was expected — never a panic.

use std::path::Path;

use twinfault_robot::{ChainSpec, RobotModel};

const GOOD: &str = include_str!("../../../robots/armpi_fpv/armpi_fpv.urdf");

fn spec() -> ChainSpec {
    ChainSpec {
        actuated: (1..=4).map(|j| format!("joint{j}")).collect(),
        end_effector: "gripper_base".into(),
    }
}

fn err(urdf: &str, spec: &ChainSpec) -> String {
    match RobotModel::from_urdf_str(urdf, Path::new("bad.urdf"), spec) {
        Ok(_) => panic!("accepted a malformed URDF"),
        Err(e) => {
            let mut s = e.to_string();
            let mut src = std::error::Error::source(&e);
            while let Some(inner) = src {
                s.push_str(": ");
                s.push_str(&inner.to_string());
                src = inner.source();
            }
            assert!(
                s.starts_with("bad.urdf"),
                "error does not name the file: {s}"
            );
            s
        }
    }
}

fn contains_all(s: &str, parts: &[&str]) {
    for p in parts {
        assert!(s.contains(p), "`{s}` does not mention `{p}`");
    }
}

#[test]
fn broken_xml() {
    let s = err(&GOOD[..GOOD.len() / 2], &spec());
    contains_all(&s, &["not a valid URDF"]);
}

#[test]
fn joint_with_missing_child_link() {
    let urdf = GOOD.replace(
        "link=\"link3\" />\n    <axis",
        "link=\"link3_typo\" />\n    <axis",
    );
    assert_ne!(urdf, GOOD);
    contains_all(
        &err(&urdf, &spec()),
        &["joint `joint3`", "child link `link3_typo`"],
    );
}

#[test]
fn joint_with_missing_parent_link() {
    let urdf = GOOD.replace(
        "<parent\n      link=\"link1\" />",
        "<parent\n      link=\"nowhere\" />",
    );
    assert_ne!(urdf, GOOD);
    contains_all(
        &err(&urdf, &spec()),
        &["joint `joint2`", "parent link `nowhere`"],
    );
}

#[test]
fn loop_between_links() {
    // link1 becomes the child of link4 as well: two parents.
    let urdf = GOOD.replace(
        "</robot>",
        "<joint name=\"back\" type=\"fixed\"><parent link=\"link4\"/><child link=\"link1\"/></joint></robot>",
    );
    contains_all(&err(&urdf, &spec()), &["not form a tree", "link1", "back"]);
    // A cycle detached from the root.
    let urdf = GOOD.replace(
        "</robot>",
        "<link name=\"a\"/><link name=\"b\"/>\
         <joint name=\"ab\" type=\"fixed\"><parent link=\"a\"/><child link=\"b\"/></joint>\
         <joint name=\"ba\" type=\"fixed\"><parent link=\"b\"/><child link=\"a\"/></joint></robot>",
    );
    contains_all(&err(&urdf, &spec()), &["not reachable", "loop"]);
}

#[test]
fn actuated_joint_that_does_not_exist() {
    let mut s = spec();
    s.actuated[2] = "joint_3".into();
    contains_all(&err(GOOD, &s), &["`joint_3`", "not a <joint>", "joint3"]);
}

#[test]
fn actuated_joint_that_is_not_revolute() {
    let mut s = spec();
    s.actuated.push("camera_joint".into());
    contains_all(&err(GOOD, &s), &["`camera_joint`", "fixed", "revolute"]);
}

#[test]
fn actuated_joint_off_the_chain_or_out_of_order() {
    let mut s = spec();
    s.actuated.push("r_joint".into());
    s.end_effector = "link4".into();
    contains_all(&err(GOOD, &s), &["`r_joint`", "not on the kinematic chain"]);
    let s = ChainSpec {
        actuated: vec!["joint2".into(), "joint1".into()],
        end_effector: "gripper_base".into(),
    };
    contains_all(&err(GOOD, &s), &["root outwards", "joint1"]);
}

#[test]
fn negative_mass() {
    let urdf = GOOD.replacen("value=\"0.063838\"", "value=\"-0.063838\"", 1);
    contains_all(
        &err(&urdf, &spec()),
        &["<inertial> of `link1`", "mass = -0.063838", ">= 0"],
    );
}

#[test]
fn nan_inertia() {
    let urdf = GOOD.replacen("ixx=\"2.8951E-05\"", "ixx=\"NaN\"", 1);
    contains_all(
        &err(&urdf, &spec()),
        &["<inertial> of `link1`", "ixx = NaN", "finite"],
    );
    let urdf = GOOD.replacen("izz=\"5.2885E-05\"", "izz=\"-5.2885E-05\"", 1);
    contains_all(&err(&urdf, &spec()), &["izz", "non-negative"]);
}

#[test]
fn unknown_end_effector_and_empty_spec() {
    let mut s = spec();
    s.end_effector = "tool0".into();
    contains_all(&err(GOOD, &s), &["end-effector link `tool0`"]);
    s.actuated.clear();
    contains_all(&err(GOOD, &s), &["no actuated joints"]);
}

#[test]
fn zero_axis() {
    let urdf = GOOD.replacen(
        "<axis\n      xyz=\"0 0 1\" />",
        "<axis\n      xyz=\"0 0 0\" />",
        1,
    );
    assert_ne!(urdf, GOOD);
    contains_all(&err(&urdf, &spec()), &["<axis> of `joint1`", "non-zero"]);
}

#[test]
fn missing_file_is_an_io_error() {
    let e = RobotModel::from_urdf_file("/nonexistent/robot.urdf", &spec()).unwrap_err();
    assert!(e.to_string().contains("/nonexistent/robot.urdf"));
}

/// Regression (found by `tests/fuzz_urdf.rs`): a link nested thousands of levels deep overflowed
/// the stack inside urdf-rs's XML deserializer and aborted the process. Now refused before
/// parsing, with the line of the first element past the limit.
#[test]
fn deeply_nested_elements_are_refused_not_a_stack_overflow() {
    let deep = "<link name=\"n\">".repeat(5000) + &"</link>".repeat(5000);
    let urdf = GOOD.replacen("</robot>", &format!("{deep}\n</robot>"), 1);
    let line = GOOD.lines().count();
    contains_all(
        &err(&urdf, &spec()),
        &[&format!("bad.urdf:{line}:"), "more than 64 levels"],
    );
    // Sixty-odd levels are still left to urdf-rs and the validation.
    let shallow = "<link name=\"n\">".repeat(60) + &"</link>".repeat(60);
    let urdf = GOOD.replacen("</robot>", &format!("{shallow}\n</robot>"), 1);
    if let Err(e) = RobotModel::from_urdf_str(&urdf, Path::new("bad.urdf"), &spec()) {
        assert!(!e.to_string().contains("levels"), "{e}");
    }
}

/// Regression (found by `tests/fuzz_urdf.rs`): origins of 1e308 m passed the finiteness check,
/// and the forward kinematics of the accepted model came out as `[NaN, -inf, inf]`.
#[test]
fn huge_but_finite_values_are_refused() {
    let urdf = GOOD.replacen("xyz=\"0 0 0.028505\"", "xyz=\"0 0 1e308\"", 1);
    assert_ne!(urdf, GOOD);
    contains_all(
        &err(&urdf, &spec()),
        &["<origin>", "xyz[2] = 1e308", "within ±1000 m"],
    );
    let urdf = GOOD.replacen("value=\"0.063838\"", "value=\"1e300\"", 1);
    contains_all(&err(&urdf, &spec()), &["mass = 1e300", "at most 1e6 kg"]);
    let urdf = GOOD.replacen("ixx=\"2.8951E-05\"", "ixx=\"1e308\"", 1);
    contains_all(&err(&urdf, &spec()), &["ixx = 1e308", "±1e6"]);
}
