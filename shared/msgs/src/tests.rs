use super::*;
use dqdmp_dq::nalgebra::{UnitQuaternion, Vector3};
use dqdmp_dq::{DqError, Udq};
use proptest::prelude::*;

/// A pose whose components are exact in binary and exactly unit, so that the decoder's
/// renormalisation leaves it bit-identical and round trips can compare with `==`.
fn pose() -> Udq {
    let q = UnitQuaternion::new_unchecked(dqdmp_dq::nalgebra::Quaternion::new(0.5, 0.5, -0.5, 0.5));
    Udq::from_rt(&q, &Vector3::new(0.25, -0.5, 1.25))
}

fn pose_sample() -> PoseSample {
    PoseSample {
        sequence: 300,
        source_time: 12.5,
        publish_time_ns: 1_700_000_000_123_456_789,
        frame: "world".into(),
        pose: Some(pose()),
        residual: Some(0.0004),
    }
}

fn arm_state() -> ArmState {
    ArmState {
        sequence: 7,
        time_ns: 42,
        pose: pose(),
        q: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
        dq: [0.0; 7],
        tracking_error_m: 1e-4,
        tracking_error_rad: 2e-4,
        status: ArmStatus::Error,
        error: Some("cartesian_motion_generator_velocity_limits_violation".into()),
        error_sequence: Some(1233),
        owner: Some("teleop/filter.host1".into()),
        refused_commands: 3,
        stream_sequence: Some(1234),
        stream: Some(StreamStats {
            received: 1240,
            executed: 1230,
            bridged_ticks: 4,
            max_bridged_run: 3,
            late: 1,
            max_arrival_gap_ms: 12.5,
            min_margin_ms: -0.5,
            success_rate: 0.97,
            min_success_rate: 0.96,
        }),
    }
}

fn set_point() -> SetPoint {
    SetPoint {
        sequence: 1000,
        time: 1.0,
        publish_time_ns: 5,
        frame: "world".into(),
        pose: pose(),
        velocity: [0.1, 0.2, 0.3, -0.1, -0.2, -0.3],
        acceleration: [1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
        status: SetPointStatus::Holding,
        source: Some(SourceRef {
            sequence: 9,
            publish_time_ns: 3,
            receive_time_ns: 4,
        }),
    }
}

fn create_demonstration() -> CreateDemonstration {
    CreateDemonstration {
        name: "foam in the box".into(),
        arms: [
            (
                "left".to_owned(),
                ArmFile {
                    format: "tum".into(),
                    data: "# t x y z qx qy qz qw\n0.0 1 2 3 0 0 0 1\n".into(),
                    body: None,
                },
            ),
            (
                "right".to_owned(),
                ArmFile {
                    format: "qtm".into(),
                    data: "NO_OF_FRAMES\t2\n".into(),
                    body: Some("wrist_r".into()),
                },
            ),
        ]
        .into_iter()
        .collect(),
    }
}

fn demonstration_info() -> DemonstrationInfo {
    DemonstrationInfo {
        id: "demo-3".into(),
        name: "foam".into(),
        created_unix_ms: 1_700_000_000_000,
        source: DemoSource::Recording,
        arms: vec![DemoArmInfo {
            arm: "left".into(),
            format: "setpoint".into(),
            samples: 301,
            duration_s: 3.0,
            rate_hz: 100.0,
        }],
    }
}

fn token() -> LeaseToken {
    LeaseToken::from_bytes(*b"0123456789abcdef")
}

fn roundtrip<T: Payload + PartialEq + std::fmt::Debug>(v: &T) {
    let bytes = encode(v).expect("encodes");
    assert_eq!(bytes[0], T::VERSION);
    let back: T = decode(&bytes).expect("decodes");
    assert_eq!(&back, v);
}

#[test]
fn every_type_round_trips() {
    roundtrip(&pose_sample());
    roundtrip(&PoseSample {
        pose: None,
        residual: None,
        ..pose_sample()
    });
    roundtrip(&set_point());
    roundtrip(&ArmCommand {
        token: token(),
        sequence: 1,
        time_ns: 2,
        pose: pose(),
        velocity: Some([0.0, 0.0, 0.1, 0.2, 0.0, 0.0]),
    });
    roundtrip(&arm_state());
    roundtrip(&ArmControlReply::State(Box::new(arm_state())));
    roundtrip(&ArmControlReply::Accepted {
        message: "reset".into(),
    });
    roundtrip(&MoveToJoints {
        q: [0.1; 7],
        speed_scale: 0.5,
    });
    roundtrip(&StopRequest { token: token() });
    roundtrip(&BrakeRequest {
        token: token(),
        from_sequence: u64::MAX,
    });
    roundtrip(&TeleopResume {
        operator: "operator/ana".into(),
    });
    roundtrip(&TeleopResumed {
        arm: "right".into(),
        owner: "teleop/robot1".into(),
        was_paused: true,
        pose: pose(),
        state_sequence: 4711,
        setpoint_sequence: Some(90_000),
    });
    roundtrip(&LeaseRequest {
        owner: "skill/exec-7".into(),
        renew: Some(token()),
    });
    roundtrip(&ArmControlReply::Leased(LeaseGrant {
        owner: "skill/exec-7".into(),
        token: token(),
        timeout_ms: 200,
    }));
    roundtrip(&ArmControlReply::Info(arm_info()));
    roundtrip(&ErrorReply {
        code: "not_found".into(),
        message: "no skill \"x\"".into(),
    });
    let summary = SkillSummary {
        name: "foam".into(),
        version: 2,
        method: LearnMethod::Coupled,
        arms: vec!["left".into(), "right".into()],
        basis: 50,
        k: 25.0,
        alpha_s: 0.1,
        duration_s: 8.0,
        demonstration: "d-1".into(),
        created_unix_ms: 1,
        training_errors: vec![TrainingError {
            arm: "left".into(),
            position_rms_m: 1e-4,
            position_max_m: 3e-4,
            rotation_rms_rad: 1e-3,
            rotation_max_rad: 2e-3,
        }],
    };
    roundtrip(&summary);
    roundtrip(&LearnRequest {
        demonstration: "d-1".into(),
        method: LearnMethod::Decoupled,
        basis: Some(30),
        k: None,
        alpha_s: Some(0.2),
    });
    roundtrip(&ExecuteRequest {
        version: None,
        tau: Tau::Value(1.5),
        start: Start::Transform(pose()),
        goals: vec![ArmGoal {
            arm: "right".into(),
            pose: pose(),
        }],
        feedback: ExecuteFeedback::default(),
    });
    roundtrip(&ExecuteRequest {
        version: Some(3),
        tau: Tau::Auto,
        start: Start::Current,
        goals: vec![],
        feedback: ExecuteFeedback {
            phase_stop: Some(1e7),
            relative: Some(400.0),
        },
    });
    roundtrip(&ExecutionStatus {
        id: "e-1".into(),
        skill: "foam".into(),
        version: 2,
        state: ExecutionState::Running,
        progress: 0.25,
        message: String::new(),
        report_json: Some("{\"ok\":true}".into()),
    });
    roundtrip(&SkillsError {
        code: "plan_rejected".into(),
        message: "too fast".into(),
        min_tau: Some(1.37),
    });
    roundtrip(&create_demonstration());
    roundtrip(&StartRecording {
        name: "live".into(),
        arms: None,
        bodies: Some(
            [("left".to_owned(), "wrist_l".to_owned())]
                .into_iter()
                .collect(),
        ),
        source: RecordingSource::Mocap,
        decimate: Some(10),
    });
    roundtrip(&RecordingInfo {
        id: "rec-1-1".into(),
        name: "live".into(),
        state: "recording".into(),
        source: RecordingSource::Setpoint,
        samples: [("left".to_owned(), 12usize)].into_iter().collect(),
    });
    roundtrip(&demonstration_info());
    roundtrip(&SkillDeleted {
        name: "foam".into(),
        versions: 3,
    });
    roundtrip(&ArmViews {
        arms: vec![
            ArmView {
                arm: "left".into(),
                age_s: Some(0.004),
                state: Some(arm_state()),
            },
            ArmView {
                arm: "right".into(),
                age_s: None,
                state: None,
            },
        ],
    });
    roundtrip(&SkillPlot {
        svg: "<svg xmlns=\"http://www.w3.org/2000/svg\"/>".into(),
    });
    roundtrip(&HealthSummary {
        service: "filter".into(),
        instance: "h.1".into(),
        version: "0.1.0".into(),
        uptime_s: 3.0,
        counters: vec![Counter {
            name: "rejected_samples".into(),
            value: 2,
        }],
    });
}

fn varint(mut x: u64, out: &mut Vec<u8>) {
    loop {
        let b = (x & 0x7f) as u8;
        x >>= 7;
        if x == 0 {
            out.push(b);
            return;
        }
        out.push(b | 0x80);
    }
}

/// The README's byte-by-byte layout of a PoseSample, built by hand (independently of serde).
#[test]
fn pose_sample_layout_matches_the_documented_bytes() {
    let s = pose_sample();
    let mut want = vec![1u8];
    varint(s.sequence, &mut want);
    want.extend_from_slice(&s.source_time.to_le_bytes());
    varint(s.publish_time_ns, &mut want);
    varint(5, &mut want);
    want.extend_from_slice(b"world");
    want.push(1);
    for c in pose().to_array() {
        want.extend_from_slice(&c.to_le_bytes());
    }
    want.push(1);
    want.extend_from_slice(&0.0004f64.to_le_bytes());
    assert_eq!(encode(&s).unwrap(), want);
    // 300 = 0xac 0x02 as LEB128.
    assert_eq!(&want[1..3], &[0xac, 0x02]);
}

#[test]
fn set_point_layout_matches_the_documented_bytes() {
    let s = set_point();
    let mut want = vec![1u8];
    varint(s.sequence, &mut want);
    want.extend_from_slice(&s.time.to_le_bytes());
    varint(s.publish_time_ns, &mut want);
    varint(5, &mut want);
    want.extend_from_slice(b"world");
    for c in pose().to_array() {
        want.extend_from_slice(&c.to_le_bytes());
    }
    for c in s.velocity.iter().chain(&s.acceleration) {
        want.extend_from_slice(&c.to_le_bytes());
    }
    want.push(2); // Holding
    want.push(1);
    varint(9, &mut want);
    varint(3, &mut want);
    varint(4, &mut want);
    assert_eq!(encode(&s).unwrap(), want);
}

fn arm_info() -> ArmInfo {
    ArmInfo {
        base_pose: pose(),
        flange_t_ee: Udq::identity(),
        initial_q: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
        lease_timeout_ms: 200,
        jitter_buffer_ms: 5,
        max_lead_ms: 500,
        state_rate_hz: 1000.0,
    }
}

fn f64s(v: &[f64], out: &mut Vec<u8>) {
    for c in v {
        out.extend_from_slice(&c.to_le_bytes());
    }
}

/// The arm README's layouts of the control protocol, built by hand (independently of serde).
#[test]
fn arm_control_layouts_match_the_documented_bytes() {
    // `reset`, `state`, `info`: no request payload. `move_to_joints`: MoveToJoints/1.
    let m = MoveToJoints {
        q: [0.5; 7],
        speed_scale: 0.25,
    };
    let mut want = vec![1u8];
    f64s(&m.q, &mut want);
    f64s(&[0.25], &mut want);
    assert_eq!(encode(&m).unwrap(), want);
    // `stop`, `release`: StopRequest/2.
    let mut want = vec![2u8];
    want.extend_from_slice(b"0123456789abcdef");
    assert_eq!(encode(&StopRequest { token: token() }).unwrap(), want);
    // `brake`: BrakeRequest/1, the token then the sequence as a varint (300 = 0xac 0x02).
    let mut want = vec![1u8];
    want.extend_from_slice(b"0123456789abcdef");
    want.extend_from_slice(&[0xac, 0x02]);
    let b = BrakeRequest {
        token: token(),
        from_sequence: 300,
    };
    assert_eq!(encode(&b).unwrap(), want);
    // ArmControlReply/4: variant 1 Accepted { message }.
    let mut want = vec![4u8, 1, 5];
    want.extend_from_slice(b"reset");
    let r = ArmControlReply::Accepted {
        message: "reset".into(),
    };
    assert_eq!(encode(&r).unwrap(), want);
    // Variant 2 Leased { owner, token, timeout_ms }.
    let mut want = vec![4u8, 2, 3];
    want.extend_from_slice(b"a/b");
    want.extend_from_slice(b"0123456789abcdef");
    varint(200, &mut want);
    let r = ArmControlReply::Leased(LeaseGrant {
        owner: "a/b".into(),
        token: token(),
        timeout_ms: 200,
    });
    assert_eq!(encode(&r).unwrap(), want);
    // Variant 3 Info.
    let i = arm_info();
    let mut want = vec![4u8, 3];
    f64s(&pose().to_array(), &mut want);
    f64s(&Udq::identity().to_array(), &mut want);
    f64s(&i.initial_q, &mut want);
    varint(200, &mut want);
    varint(5, &mut want);
    varint(500, &mut want);
    f64s(&[1000.0], &mut want);
    assert_eq!(encode(&ArmControlReply::Info(i)).unwrap(), want);
    // Variant 0 State: the ArmState body without its own version byte.
    let st = arm_state();
    let mut want = vec![4u8, 0];
    want.extend_from_slice(&encode(&st).unwrap()[1..]);
    assert_eq!(encode(&ArmControlReply::State(Box::new(st))).unwrap(), want);
    // Error/1: code, message.
    let mut want = vec![1u8, 10];
    want.extend_from_slice(b"arm_leased");
    varint(3, &mut want);
    want.extend_from_slice(b"x y");
    let e = ErrorReply {
        code: "arm_leased".into(),
        message: "x y".into(),
    };
    assert_eq!(encode(&e).unwrap(), want);
}

/// The README's layout of an ArmState, field by field.
#[test]
fn arm_state_layout_matches_the_documented_bytes() {
    let s = arm_state();
    let mut want = vec![3u8];
    varint(s.sequence, &mut want);
    varint(s.time_ns, &mut want);
    f64s(&pose().to_array(), &mut want);
    f64s(&s.q, &mut want);
    f64s(&s.dq, &mut want);
    f64s(&[s.tracking_error_m, s.tracking_error_rad], &mut want);
    want.push(4); // Error
    let e = b"cartesian_motion_generator_velocity_limits_violation";
    want.push(1);
    varint(e.len() as u64, &mut want);
    want.extend_from_slice(e);
    want.push(1);
    varint(1233, &mut want);
    want.push(1);
    varint(19, &mut want);
    want.extend_from_slice(b"teleop/filter.host1");
    varint(3, &mut want);
    want.push(1);
    varint(1234, &mut want);
    want.push(1);
    for v in [1240, 1230, 4, 3, 1] {
        varint(v, &mut want);
    }
    f64s(&[12.5, -0.5, 0.97, 0.96], &mut want);
    assert_eq!(encode(&s).unwrap(), want);
}

#[test]
fn the_sequence_of_a_broken_command_is_readable() {
    let c = ArmCommand {
        token: token(),
        sequence: 300,
        time_ns: 2,
        pose: pose(),
        velocity: None,
    };
    let mut bytes = encode(&c).unwrap();
    assert_eq!(ArmCommand::sequence_of(&bytes), Some(300));
    // Break the pose (its first component): the body no longer validates, the sequence stays.
    let at = 1 + 16 + 2 + 1;
    bytes[at..at + 8].copy_from_slice(&5.0f64.to_le_bytes());
    assert!(decode::<ArmCommand>(&bytes).is_err());
    assert_eq!(ArmCommand::sequence_of(&bytes), Some(300));
    assert_eq!(ArmCommand::sequence_of(&bytes[..18]), None);
    bytes[0] = 1;
    assert_eq!(ArmCommand::sequence_of(&bytes), None);
}

#[test]
fn encoding_names_the_schema() {
    assert_eq!(
        encoding::<PoseSample>().to_string(),
        "application/postcard;dqdmp/Pose/1"
    );
    assert_eq!(schema::<SetPoint>(), "dqdmp/SetPoint/1");
    assert!(encoding_matches::<PoseSample>(&encoding::<PoseSample>()));
    assert!(encoding_matches::<PoseSample>(
        &zenoh::bytes::Encoding::default()
    ));
    assert!(!encoding_matches::<PoseSample>(&encoding::<SetPoint>()));
    assert!(!encoding_matches::<PoseSample>(
        &zenoh::bytes::Encoding::TEXT_PLAIN
    ));
}

#[test]
fn bad_bytes_give_typed_errors() {
    let good = encode(&pose_sample()).unwrap();
    assert_eq!(decode::<PoseSample>(&[]), Err(DecodeError::Empty));
    let mut v2 = good.clone();
    v2[0] = 2;
    assert!(matches!(
        decode::<PoseSample>(&v2),
        Err(DecodeError::Version {
            found: 2,
            expected: 1,
            ..
        })
    ));
    let mut long = good.clone();
    long.push(0);
    assert!(matches!(
        decode::<PoseSample>(&long),
        Err(DecodeError::TrailingBytes { count: 1, .. })
    ));
    for cut in 1..good.len() {
        assert!(
            matches!(
                decode::<PoseSample>(&good[..cut]),
                Err(DecodeError::Malformed { .. })
            ),
            "cut at {cut}"
        );
    }
    let huge = vec![1u8; MAX_PAYLOAD_LEN + 1];
    assert!(matches!(
        decode::<PoseSample>(&huge),
        Err(DecodeError::TooLarge { .. })
    ));
}

/// Offset of the pose's first f64 in `pose_sample()`'s encoding.
const POSE_AT: usize = 1 + 2 + 8 + 9 + 1 + 5 + 1;

#[test]
fn invalid_poses_and_values_are_refused() {
    let good = encode(&pose_sample()).unwrap();
    let mut nan = good.clone();
    nan[POSE_AT..POSE_AT + 8].copy_from_slice(&f64::NAN.to_le_bytes());
    assert_eq!(
        decode::<PoseSample>(&nan),
        Err(DecodeError::Pose(DqError::NonFinite))
    );
    let mut scaled = good.clone();
    for i in 0..4 {
        let at = POSE_AT + 8 * i;
        let c = f64::from_le_bytes(scaled[at..at + 8].try_into().unwrap());
        scaled[at..at + 8].copy_from_slice(&(1.5 * c).to_le_bytes());
    }
    assert!(matches!(
        decode::<PoseSample>(&scaled),
        Err(DecodeError::Pose(DqError::NonUnitReal { .. }))
    ));
    let mut t_inf = good.clone();
    t_inf[3..11].copy_from_slice(&f64::INFINITY.to_le_bytes());
    assert_eq!(
        decode::<PoseSample>(&t_inf),
        Err(DecodeError::Invalid(ValidationError::NonFinite {
            field: "source_time"
        }))
    );
    let mut frame = good;
    frame[21] = b'*';
    assert!(matches!(
        decode::<PoseSample>(&frame),
        Err(DecodeError::Invalid(ValidationError::Invalid {
            field: "frame",
            ..
        }))
    ));
    // Encoding refuses what decoding would refuse.
    let bad = SetPoint {
        velocity: [f64::NAN; 6],
        ..set_point()
    };
    assert!(matches!(encode(&bad), Err(EncodeError::Invalid(_))));
}

fn try_all(bytes: &[u8]) {
    // Each decode either fails with a typed error or yields a value that passes validation.
    fn one<T: Payload>(b: &[u8]) {
        if let Ok(v) = decode::<T>(b) {
            assert!(v.validate().is_ok());
            assert!(encode(&v).is_ok());
        }
    }
    one::<PoseSample>(bytes);
    one::<SetPoint>(bytes);
    one::<ArmCommand>(bytes);
    one::<ArmState>(bytes);
    one::<ArmControlReply>(bytes);
    one::<MoveToJoints>(bytes);
    one::<StopRequest>(bytes);
    one::<TeleopResume>(bytes);
    one::<TeleopResumed>(bytes);
    one::<LeaseRequest>(bytes);
    one::<ErrorReply>(bytes);
    one::<SkillSummary>(bytes);
    one::<LearnRequest>(bytes);
    one::<ExecuteRequest>(bytes);
    one::<ExecutionStatus>(bytes);
    one::<HealthSummary>(bytes);
    one::<SkillsError>(bytes);
    one::<CreateDemonstration>(bytes);
    one::<StartRecording>(bytes);
    one::<RecordingInfo>(bytes);
    one::<DemonstrationInfo>(bytes);
    one::<SkillDeleted>(bytes);
    one::<SkillPlot>(bytes);
    one::<ArmViews>(bytes);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        try_all(&bytes);
        let mut versioned = vec![1u8];
        versioned.extend_from_slice(&bytes);
        try_all(&versioned);
    }

    #[test]
    fn mutated_valid_payloads_never_panic(
        which in 0usize..6,
        flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6),
        cut in any::<usize>(),
    ) {
        let mut b = match which {
            0 => encode(&pose_sample()).unwrap(),
            5 => encode(&LeaseRequest { owner: "skill/exec-7".into(), renew: Some(token()) }).unwrap(),
            1 => encode(&set_point()).unwrap(),
            2 => encode(&arm_state()).unwrap(),
            3 => encode(&create_demonstration()).unwrap(),
            _ => encode(&demonstration_info()).unwrap(),
        };
        for (at, x) in flips {
            let n = b.len();
            b[at % n] ^= x;
        }
        let n = b.len();
        b.truncate(1 + cut % n);
        try_all(&b);
    }
}

/// The stop request's layout by hand (version, the 16 token bytes), and the lease request's
/// label checked like any owner label.
#[test]
fn stop_and_lease_requests_decode_bounded_and_refuse_bad_owners() {
    let good = StopRequest { token: token() };
    let mut want = vec![2u8];
    want.extend_from_slice(b"0123456789abcdef");
    assert_eq!(encode(&good).unwrap(), want);
    for cut in 1..want.len() {
        assert!(
            matches!(
                decode::<StopRequest>(&want[..cut]),
                Err(DecodeError::Malformed { .. })
            ),
            "cut at {cut}"
        );
    }
    let mut long = want.clone();
    long.push(0);
    assert!(matches!(
        decode::<StopRequest>(&long),
        Err(DecodeError::TrailingBytes { count: 1, .. })
    ));
    // A version 1 stop (an owner string) is refused by its version byte.
    assert!(matches!(
        decode::<StopRequest>(&[1, 3, b'a', b'b', b'c']),
        Err(DecodeError::Version {
            found: 1,
            expected: 2,
            ..
        })
    ));
    for owner in [String::new(), "two words".into(), "x".repeat(129)] {
        let bad = LeaseRequest { owner, renew: None };
        assert!(matches!(encode(&bad), Err(EncodeError::Invalid(_))));
        let mut bytes = vec![1u8];
        bytes.extend(postcard::to_allocvec(&bad).unwrap());
        assert!(
            matches!(
                decode::<LeaseRequest>(&bytes),
                Err(DecodeError::Invalid(ValidationError::Invalid {
                    field: "owner",
                    ..
                }))
            ),
            "{bad:?}"
        );
    }
}

/// The token never shows in a log line, and equal means every byte equal.
#[test]
fn lease_tokens_are_redacted_and_compared_whole() {
    let t = token();
    let printed = format!(
        "{t:?} {:?} {:?}",
        StopRequest { token: t },
        ArmControlReply::Leased(LeaseGrant {
            owner: "o".into(),
            token: t,
            timeout_ms: 1
        })
    );
    assert!(!printed.contains("0123"), "{printed}");
    assert!(!printed.contains("48, 49"), "{printed}");
    assert_eq!(t, token());
    for i in 0..LeaseToken::LEN {
        let mut b = *b"0123456789abcdef";
        b[i] ^= 1;
        assert_ne!(LeaseToken::from_bytes(b), t, "byte {i}");
    }
}

#[test]
fn uploads_may_exceed_the_stream_limit_and_stay_bounded() {
    // Two arms of the 200 kB TUM recording are more than a streamed payload may be, and must
    // still travel; the upload limit itself holds in both directions.
    let mut big = create_demonstration();
    let data = "0.0 1 2 3 0 0 0 1\n".repeat(MAX_PAYLOAD_LEN / 10);
    for f in big.arms.values_mut() {
        f.data = data.clone();
    }
    let bytes = encode(&big).unwrap();
    assert!(bytes.len() > 2 * MAX_PAYLOAD_LEN);
    assert_eq!(decode::<CreateDemonstration>(&bytes).unwrap(), big);
    let mut huge = create_demonstration();
    huge.arms
        .values_mut()
        .for_each(|f| f.data = "x".repeat(MAX_UPLOAD_LEN));
    assert!(matches!(
        encode(&huge),
        Err(EncodeError::TooLarge {
            max: MAX_UPLOAD_LEN,
            ..
        })
    ));
    let mut over = vec![1u8; MAX_UPLOAD_LEN + 1];
    over[0] = CreateDemonstration::VERSION;
    assert!(matches!(
        decode::<CreateDemonstration>(&over),
        Err(DecodeError::TooLarge { .. })
    ));
    // A streamed type keeps the small limit.
    assert!(matches!(
        decode::<DemonstrationInfo>(&bytes),
        Err(DecodeError::TooLarge {
            max: MAX_PAYLOAD_LEN,
            ..
        })
    ));
}

#[test]
fn skills_replies_reject_what_a_client_could_not_use() {
    let mut d = demonstration_info();
    d.arms[0].rate_hz = f64::NAN;
    assert!(matches!(encode(&d), Err(EncodeError::Invalid(_))));
    let mut d = demonstration_info();
    d.id = "a/b".into();
    assert!(matches!(encode(&d), Err(EncodeError::Invalid(_))));
    let e = SkillsError {
        code: "plan_rejected".into(),
        message: String::new(),
        min_tau: Some(-1.0),
    };
    assert!(matches!(encode(&e), Err(EncodeError::Invalid(_))));
    // A demonstration name is the user's text: the wire carries what the service stored.
    let mut d = demonstration_info();
    d.name = "tab\there, ünïcode".into();
    roundtrip(&d);
}

#[test]
fn execution_state_names_are_distinct_and_final_states_are_the_last_three() {
    let names: std::collections::BTreeSet<_> =
        ExecutionState::ALL.iter().map(|s| s.as_str()).collect();
    assert_eq!(names.len(), ExecutionState::ALL.len());
    assert_eq!(
        ExecutionState::ALL.map(ExecutionState::is_final),
        [false, false, true, true, true]
    );
    assert_eq!(ExecutionState::Cancelled.as_str(), "cancelled");
}

#[test]
fn rigid_transforms_round_trip_and_bad_ones_are_errors() {
    let x = Udq::from_rt(
        &UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
        &Vector3::new(0.1, -0.2, 0.3),
    );
    let t = RigidTransform::from_udq(&x);
    assert!(t.to_udq().unwrap().dist_up_to_sign(&x) < 1e-15);
    let parsed: RigidTransform = serde_json::from_str(r#"{"translation": [1, 2, 3]}"#).unwrap();
    assert_eq!(parsed.rotation, [1.0, 0.0, 0.0, 0.0]);
    assert_eq!(
        parsed.to_udq().unwrap().translation(),
        Vector3::new(1.0, 2.0, 3.0)
    );
    let bad = RigidTransform {
        rotation: [2.0, 0.0, 0.0, 0.0],
        ..RigidTransform::default()
    };
    assert!(matches!(bad.to_udq(), Err(DqError::NonUnitReal { .. })));
    let nan = RigidTransform {
        translation: [f64::NAN, 0.0, 0.0],
        ..RigidTransform::default()
    };
    assert!(matches!(nan.to_udq(), Err(DqError::NonFinite)));
    assert!(serde_json::from_str::<RigidTransform>(r#"{"rotaton": [1, 0, 0, 0]}"#).is_err());
}

#[test]
fn execute_feedback_is_appended_and_checked() {
    assert_eq!(schema::<ExecuteRequest>(), "dqdmp/ExecuteRequest/2");
    let req = |feedback| ExecuteRequest {
        version: None,
        tau: Tau::Default,
        start: Start::Current,
        goals: vec![],
        feedback,
    };
    // Version, version None, tau Default, start Current, no goals, then the two options.
    let off = encode(&req(ExecuteFeedback::default())).unwrap();
    assert_eq!(off, [2, 0, 0, 0, 0, 0, 0]);
    let on = encode(&req(ExecuteFeedback {
        phase_stop: Some(0.0),
        relative: Some(400.0),
    }))
    .unwrap();
    let mut want = vec![2, 0, 0, 0, 0, 1];
    want.extend_from_slice(&0.0f64.to_le_bytes());
    want.push(1);
    want.extend_from_slice(&400.0f64.to_le_bytes());
    assert_eq!(on, want);
    // The layout before `feedback` is refused by its version byte, not misread.
    let mut v1 = off.clone();
    v1[0] = 1;
    v1.truncate(5);
    assert!(matches!(
        decode::<ExecuteRequest>(&v1),
        Err(DecodeError::Version { .. })
    ));
    for (phase_stop, relative, field) in [
        (Some(-1.0), None, "feedback.phase_stop"),
        (None, Some(f64::NAN), "feedback.relative"),
        (None, Some(f64::INFINITY), "feedback.relative"),
    ] {
        let bad = req(ExecuteFeedback {
            phase_stop,
            relative,
        });
        let e = bad.validate().unwrap_err();
        assert!(e.to_string().contains(field), "{e}");
        assert!(matches!(encode(&bad), Err(EncodeError::Invalid(_))));
    }
}

/// The README's layouts of the teleoperation resume, built by hand.
#[test]
fn teleop_resume_layouts_match_the_documented_bytes() {
    let mut want = vec![1u8, 2];
    want.extend_from_slice(b"gw");
    assert_eq!(
        encode(&TeleopResume {
            operator: "gw".into()
        })
        .unwrap(),
        want
    );
    let r = TeleopResumed {
        arm: "left".into(),
        owner: "t/1".into(),
        was_paused: true,
        pose: pose(),
        state_sequence: 300,
        setpoint_sequence: None,
    };
    let mut want = vec![1u8, 4];
    want.extend_from_slice(b"left");
    want.push(3);
    want.extend_from_slice(b"t/1");
    want.push(1);
    f64s(&pose().to_array(), &mut want);
    varint(300, &mut want);
    want.push(0);
    assert_eq!(encode(&r).unwrap(), want);
    let bad = TeleopResume {
        operator: String::new(),
    };
    assert!(matches!(encode(&bad), Err(EncodeError::Invalid(_))));
}
