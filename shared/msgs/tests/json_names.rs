//! Enums on the wire and in JSON: postcard writes each as its variant index (so the serde
//! names never change a payload's bytes), JSON as the lowercase names the HTTP API documents.
#![allow(clippy::unwrap_used)]

use dqdmp_msgs::{ArmStatus, ExecutionState, ExecutionStatus, LearnMethod};

/// The serde names serve the self-describing formats only: postcard still writes each enum as
/// its variant index (the wire bytes of every payload are unchanged), while JSON carries the
/// lowercase names the HTTP API documents.
#[test]
fn enums_are_indices_on_the_wire_and_names_in_json() {
    let cases: [(Vec<u8>, serde_json::Value, &str); 12] = [
        (
            postcard::to_stdvec(&LearnMethod::Coupled).unwrap(),
            serde_json::to_value(LearnMethod::Coupled).unwrap(),
            "coupled",
        ),
        (
            postcard::to_stdvec(&LearnMethod::Decoupled).unwrap(),
            serde_json::to_value(LearnMethod::Decoupled).unwrap(),
            "decoupled",
        ),
        (
            postcard::to_stdvec(&ExecutionState::Pending).unwrap(),
            serde_json::to_value(ExecutionState::Pending).unwrap(),
            "pending",
        ),
        (
            postcard::to_stdvec(&ExecutionState::Running).unwrap(),
            serde_json::to_value(ExecutionState::Running).unwrap(),
            "running",
        ),
        (
            postcard::to_stdvec(&ExecutionState::Succeeded).unwrap(),
            serde_json::to_value(ExecutionState::Succeeded).unwrap(),
            "succeeded",
        ),
        (
            postcard::to_stdvec(&ExecutionState::Failed).unwrap(),
            serde_json::to_value(ExecutionState::Failed).unwrap(),
            "failed",
        ),
        (
            postcard::to_stdvec(&ExecutionState::Cancelled).unwrap(),
            serde_json::to_value(ExecutionState::Cancelled).unwrap(),
            "cancelled",
        ),
        (
            postcard::to_stdvec(&ArmStatus::Idle).unwrap(),
            serde_json::to_value(ArmStatus::Idle).unwrap(),
            "idle",
        ),
        (
            postcard::to_stdvec(&ArmStatus::Following).unwrap(),
            serde_json::to_value(ArmStatus::Following).unwrap(),
            "following",
        ),
        (
            postcard::to_stdvec(&ArmStatus::Stopping).unwrap(),
            serde_json::to_value(ArmStatus::Stopping).unwrap(),
            "stopping",
        ),
        (
            postcard::to_stdvec(&ArmStatus::MovingJoints).unwrap(),
            serde_json::to_value(ArmStatus::MovingJoints).unwrap(),
            "moving_joints",
        ),
        (
            postcard::to_stdvec(&ArmStatus::Error).unwrap(),
            serde_json::to_value(ArmStatus::Error).unwrap(),
            "error",
        ),
    ];
    let indices = [0u8, 1, 0, 1, 2, 3, 4, 0, 1, 2, 3, 4];
    for ((bytes, json, name), index) in cases.into_iter().zip(indices) {
        assert_eq!(bytes, [index], "{name}");
        assert_eq!(json, serde_json::Value::from(name));
    }
    for s in ExecutionState::ALL {
        assert_eq!(serde_json::to_value(s).unwrap(), s.as_str());
    }
    // An execution status and an arm state as postcard: the state byte follows the fields
    // before it, unchanged.
    let st = ExecutionStatus {
        id: "e".into(),
        skill: "s".into(),
        version: 1,
        state: ExecutionState::Cancelled,
        progress: 0.0,
        message: String::new(),
        report_json: None,
    };
    assert_eq!(
        postcard::to_stdvec(&st).unwrap(),
        [1, b'e', 1, b's', 1, 4, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]
    );
    // Skills stored with the capitalised names before still read.
    let old: LearnMethod = serde_json::from_str("\"Decoupled\"").unwrap();
    assert_eq!(old, LearnMethod::Decoupled);
}
