use proptest::prelude::*;

use super::*;

const ALL_PHASES: [Phase; 10] = [
    Phase::Idle,
    Phase::Homing,
    Phase::Approach,
    Phase::Grasp,
    Phase::Insert,
    Phase::LocalizeTip,
    Phase::PullOut,
    Phase::Handover,
    Phase::Knot,
    Phase::Done,
];

fn run(total: usize, events: &[Event]) -> Task {
    let mut t = Task::new(total);
    for e in events {
        t.handle(*e)
            .unwrap_or_else(|r| panic!("setup event {e} rejected: {r}"));
    }
    t
}

fn prim(kind: PrimitiveKind, stitch: usize) -> Event {
    Event::Primitive { kind, stitch }
}

/// Column names of the table below, each with the event it sends.
fn columns() -> Vec<(&'static str, Event)> {
    vec![
        ("enable", Event::Enable),
        ("disable", Event::Disable),
        ("home", Event::Home),
        ("home_reached", Event::HomeReached),
        ("go", Event::Go),
        ("prim", prim(PrimitiveKind::Approach, 0)),
        ("prim_wrong", prim(PrimitiveKind::Insert, 0)),
        ("succeeded", Event::PrimitiveSucceeded),
        ("failed", Event::PrimitiveFailed),
        ("pause", Event::Pause),
        ("resume", Event::Resume),
        ("abort", Event::Abort),
        ("reset", Event::Reset),
        ("e_stop", Event::EStop),
        ("e_stop_release", Event::EStopRelease),
        ("load", Event::Load { total_stitches: 3 }),
    ]
}

fn p(s: &str) -> Phase {
    serde_json::from_value(serde_json::Value::String(s.to_owned())).unwrap()
}

fn m(s: &str) -> MetaState {
    serde_json::from_value(serde_json::Value::String(s.to_owned())).unwrap()
}

/// Every (state, event) pair: the accepted ones with their outcome (phase, meta-state, command),
/// every other column rejected with the state unchanged. Written from the module's outcome table,
/// not from the code.
#[test]
fn every_state_event_pair_has_the_documented_outcome() {
    use Event as E;
    use PrimitiveKind as K;
    let approach0 = Command::StartPrimitive {
        kind: K::Approach,
        stitch: 0,
    };
    let done1: Vec<Event> = [E::Enable, E::Home, E::HomeReached]
        .into_iter()
        .chain(
            K::ALL
                .iter()
                .flat_map(|k| [prim(*k, 0), E::PrimitiveSucceeded]),
        )
        .collect();
    type Row = (&'static str, &'static str, Command);
    type State = (&'static str, usize, Vec<Event>, Vec<(&'static str, Row)>);
    let states: Vec<State> = vec![
        (
            "disabled",
            2,
            vec![],
            vec![
                ("enable", ("idle", "enabled", Command::None)),
                ("e_stop", ("idle", "fault", Command::Stop)),
                ("load", ("idle", "disabled", Command::None)),
            ],
        ),
        (
            "enabled, not homed",
            2,
            vec![E::Enable],
            vec![
                ("disable", ("idle", "disabled", Command::None)),
                ("home", ("homing", "enabled", Command::StartHoming)),
                ("go", ("homing", "enabled", Command::StartHoming)),
                ("pause", ("idle", "paused", Command::None)),
                ("reset", ("idle", "enabled", Command::None)),
                ("e_stop", ("idle", "fault", Command::Stop)),
                ("load", ("idle", "enabled", Command::None)),
            ],
        ),
        (
            "homing",
            2,
            vec![E::Enable, E::Home],
            vec![
                ("disable", ("idle", "disabled", Command::Stop)),
                ("home_reached", ("approach", "enabled", Command::None)),
                ("failed", ("idle", "fault", Command::Stop)),
                ("pause", ("homing", "paused", Command::Hold)),
                ("abort", ("idle", "enabled", Command::Stop)),
                ("e_stop", ("idle", "fault", Command::Stop)),
            ],
        ),
        (
            "ready",
            2,
            vec![E::Enable, E::Home, E::HomeReached],
            vec![
                ("disable", ("idle", "disabled", Command::None)),
                ("home", ("homing", "enabled", Command::StartHoming)),
                ("go", ("approach", "enabled", approach0)),
                ("prim", ("approach", "enabled", approach0)),
                ("pause", ("approach", "paused", Command::None)),
                ("reset", ("idle", "enabled", Command::None)),
                ("e_stop", ("approach", "fault", Command::Stop)),
                ("load", ("approach", "enabled", Command::None)),
            ],
        ),
        (
            "running one primitive",
            2,
            vec![E::Enable, E::Home, E::HomeReached, prim(K::Approach, 0)],
            vec![
                ("disable", ("idle", "disabled", Command::Stop)),
                ("succeeded", ("grasp", "enabled", Command::None)),
                ("failed", ("approach", "fault", Command::Stop)),
                ("pause", ("approach", "paused", Command::Hold)),
                ("abort", ("approach", "enabled", Command::Stop)),
                ("e_stop", ("approach", "fault", Command::Stop)),
            ],
        ),
        (
            "running under go",
            2,
            vec![E::Enable, E::Go, E::HomeReached],
            vec![
                ("disable", ("idle", "disabled", Command::Stop)),
                (
                    "succeeded",
                    (
                        "grasp",
                        "enabled",
                        Command::StartPrimitive {
                            kind: K::Grasp,
                            stitch: 0,
                        },
                    ),
                ),
                ("failed", ("approach", "fault", Command::Stop)),
                ("pause", ("approach", "paused", Command::Hold)),
                ("abort", ("approach", "enabled", Command::Stop)),
                ("e_stop", ("approach", "fault", Command::Stop)),
            ],
        ),
        (
            "paused while running",
            2,
            vec![
                E::Enable,
                E::Home,
                E::HomeReached,
                prim(K::Approach, 0),
                E::Pause,
            ],
            vec![
                ("disable", ("idle", "disabled", Command::Stop)),
                ("resume", ("approach", "enabled", Command::Resume)),
                ("abort", ("approach", "enabled", Command::Stop)),
                ("reset", ("idle", "enabled", Command::Stop)),
                ("e_stop", ("approach", "fault", Command::Stop)),
            ],
        ),
        (
            "paused idle",
            2,
            vec![E::Enable, E::Home, E::HomeReached, E::Pause],
            vec![
                ("disable", ("idle", "disabled", Command::None)),
                ("resume", ("approach", "enabled", Command::None)),
                ("reset", ("idle", "enabled", Command::None)),
                ("e_stop", ("approach", "fault", Command::Stop)),
            ],
        ),
        (
            "fault, e-stop latched",
            2,
            vec![E::Enable, E::Home, E::HomeReached, E::EStop],
            vec![
                ("e_stop", ("approach", "fault", Command::Stop)),
                ("e_stop_release", ("approach", "fault", Command::None)),
            ],
        ),
        (
            "fault",
            2,
            vec![
                E::Enable,
                E::Home,
                E::HomeReached,
                E::EStop,
                E::EStopRelease,
            ],
            vec![
                ("reset", ("idle", "enabled", Command::None)),
                ("e_stop", ("approach", "fault", Command::Stop)),
            ],
        ),
        (
            "done",
            1,
            done1,
            vec![
                ("disable", ("done", "disabled", Command::None)),
                ("home", ("homing", "enabled", Command::StartHoming)),
                ("pause", ("done", "paused", Command::None)),
                ("reset", ("idle", "enabled", Command::None)),
                ("e_stop", ("done", "fault", Command::Stop)),
                ("load", ("approach", "enabled", Command::None)),
            ],
        ),
    ];
    let mut pairs = 0;
    for (name, total, setup, accepted) in &states {
        let base = run(*total, setup);
        for (col, event) in columns() {
            pairs += 1;
            let mut t = base.clone();
            let got = t.handle(event);
            match accepted.iter().find(|(c, _)| *c == col) {
                Some((_, (phase, meta, command))) => {
                    let tr = got.unwrap_or_else(|r| panic!("{name} + {col}: rejected: {r}"));
                    assert_eq!(
                        (tr.to_phase, tr.to_meta, tr.command),
                        (p(phase), m(meta), *command),
                        "{name} + {col}"
                    );
                    assert_eq!(tr.from_phase, base.state().phase(), "{name} + {col}");
                    assert_eq!(
                        (t.state().phase(), t.state().meta_state()),
                        (p(phase), m(meta))
                    );
                }
                None => {
                    let r = got.expect_err(&format!("{name} + {col}: accepted"));
                    assert_eq!(r.got, event);
                    assert_eq!(r.expected, base.allowed(), "{name} + {col}");
                    assert!(!r.expected.contains(&event), "{name} + {col}");
                    assert_eq!(
                        t.state(),
                        base.state(),
                        "{name} + {col}: rejection changed the state"
                    );
                }
            }
        }
    }
    assert_eq!(pairs, 11 * 16);
}

/// The world as the needle's holder must be before each primitive (by hand from §6).
fn expected_holder(next: PrimitiveKind) -> (NeedleHolder, bool) {
    use PrimitiveKind as K;
    match next {
        K::Approach | K::Grasp => (NeedleHolder::None, false),
        K::Insert => (NeedleHolder::Primary, false),
        K::LocalizeTip | K::PullOut => (NeedleHolder::Primary, true),
        K::Handover => (NeedleHolder::Secondary, false),
        K::Knot => (NeedleHolder::Primary, false),
    }
}

/// Go drives the whole plan: the loop answers each command with its completion event until done.
#[test]
fn go_runs_every_stitch_in_order() {
    let total = 3;
    let mut t = Task::new(total);
    t.handle(Event::Enable).unwrap();
    let mut cmd = t.handle(Event::Go).unwrap().command;
    let mut started = Vec::new();
    for _ in 0..100 {
        let ev = match cmd {
            Command::StartHoming => Event::HomeReached,
            Command::StartPrimitive { kind, stitch } => {
                started.push((kind, stitch));
                assert_eq!(
                    (t.state().needle_holder(), t.state().needle_in_tissue()),
                    expected_holder(kind)
                );
                Event::PrimitiveSucceeded
            }
            Command::None => break,
            other => panic!("unexpected {other:?}"),
        };
        cmd = t.handle(ev).unwrap().command;
    }
    let want: Vec<_> = (0..total)
        .flat_map(|s| PrimitiveKind::ALL.iter().map(move |k| (*k, s)))
        .collect();
    assert_eq!(started, want);
    let st = t.status();
    assert_eq!(
        (st.phase, st.meta_state, st.stitch, st.completed_stitches),
        (Phase::Done, MetaState::Enabled, None, 3)
    );
    assert_eq!(st.needle_holder, NeedleHolder::None);
    assert!(!st.auto);
    // Log: 1 enable + 1 go + 1 home_reached + 21 successes, all accepted, numbered in order.
    assert_eq!(t.log().len(), 24);
    assert!(
        t.log()
            .iter()
            .enumerate()
            .all(|(i, e)| e.accepted && e.seq == i as u64)
    );
}

#[test]
fn single_primitives_name_what_is_expected() {
    let mut t = run(2, &[Event::Enable, Event::Home, Event::HomeReached]);
    let r = t.handle(prim(PrimitiveKind::Insert, 0)).unwrap_err();
    assert!(r.expected.contains(&prim(PrimitiveKind::Approach, 0)));
    assert!(
        r.to_string().contains("primitive approach for stitch 0"),
        "{r}"
    );
    let r = t.handle(prim(PrimitiveKind::Approach, 1)).unwrap_err();
    assert_eq!(r.reason, "not the next primitive of the current stitch");
    // Abort leaves the world as it was: the grasp can be retried.
    for k in [PrimitiveKind::Approach, PrimitiveKind::Grasp] {
        t.handle(prim(k, 0)).unwrap();
        if k == PrimitiveKind::Grasp {
            t.handle(Event::Abort).unwrap();
            assert_eq!(t.state().needle_holder(), NeedleHolder::None);
            t.handle(prim(k, 0)).unwrap();
        }
        t.handle(Event::PrimitiveSucceeded).unwrap();
    }
    assert_eq!(t.state().needle_holder(), NeedleHolder::Primary);
    assert_eq!(
        t.status().expected_primitive,
        Some(Activity::Primitive {
            kind: PrimitiveKind::Insert,
            stitch: 0
        })
    );
}

#[test]
fn status_json_shape() {
    let t = run(10, &[Event::Enable]);
    let v = serde_json::to_value(t.status()).unwrap();
    for key in [
        "phase",
        "meta_state",
        "stitch",
        "completed_stitches",
        "total_stitches",
        "needle_holder",
        "allowed",
    ] {
        assert!(v.get(key).is_some(), "{key} missing in {v}");
    }
    assert_eq!(v["phase"], "idle");
    assert_eq!(v["meta_state"], "enabled");
    assert_eq!(v["stitch"], 0);
    assert_eq!(v["needle_holder"], "none");
    assert!(
        v["allowed"]
            .as_array()
            .unwrap()
            .contains(&serde_json::json!("go"))
    );
    let e: Event =
        serde_json::from_str(r#"{"event":"primitive","kind":"pull_out","stitch":3}"#).unwrap();
    assert_eq!(e, prim(PrimitiveKind::PullOut, 3));
    let e: Event = serde_json::from_str(r#"{"event":"e_stop"}"#).unwrap();
    assert_eq!(e, Event::EStop);
    for ph in ALL_PHASES {
        let s = serde_json::to_value(ph).unwrap();
        assert_eq!(p(s.as_str().unwrap()), ph);
    }
    assert_eq!(
        serde_json::to_value(Phase::LocalizeTip).unwrap(),
        "localize_tip"
    );
}

fn any_event() -> impl Strategy<Value = Event> {
    let kind = prop::sample::select(PrimitiveKind::ALL.to_vec());
    prop_oneof![
        1 => Just(Event::Enable),
        1 => Just(Event::Disable),
        1 => Just(Event::Home),
        3 => Just(Event::HomeReached),
        2 => Just(Event::Go),
        1 => (kind, 0usize..4).prop_map(|(kind, stitch)| Event::Primitive { kind, stitch }),
        6 => Just(Event::PrimitiveSucceeded),
        1 => Just(Event::PrimitiveFailed),
        1 => Just(Event::Pause),
        2 => Just(Event::Resume),
        1 => Just(Event::Abort),
        2 => Just(Event::Reset),
        1 => Just(Event::EStop),
        1 => Just(Event::EStopRelease),
        1 => (0usize..4).prop_map(|n| Event::Load { total_stitches: n }),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn invariants_hold_over_random_event_sequences(
        total in 0usize..4,
        events in prop::collection::vec(any_event(), 0..200),
    ) {
        let mut t = Task::new(total);
        let mut t2 = Task::new(total);
        for e in events {
            let before = *t.state();
            let allowed = t.allowed();
            let allowed_kinds = t.state().allowed_kinds();
            let out = t.handle(e);
            // Deterministic: a replica fed the same events agrees.
            prop_assert_eq!(out.clone(), t2.handle(e));
            // handle accepts exactly what allowed() lists (by kind; the primitive exactly).
            let listed = match e {
                Event::Primitive { .. } => allowed.contains(&e),
                _ => allowed_kinds.contains(&e.kind()),
            };
            prop_assert_eq!(out.is_ok(), listed, "{} in {:?}", e, before);
            let s = *t.state();
            match &out {
                Ok(tr) => {
                    // One primitive at a time: motion starts only from rest or when the previous
                    // motion just completed.
                    if matches!(tr.command, Command::StartHoming | Command::StartPrimitive { .. }) {
                        prop_assert!(
                            before.running().is_none()
                                || matches!(e, Event::PrimitiveSucceeded | Event::HomeReached)
                        );
                        // No motion accepted in fault or paused (or disabled).
                        prop_assert_eq!(before.meta_state(), MetaState::Enabled);
                    }
                }
                Err(r) => {
                    prop_assert_eq!(&before, &s);
                    prop_assert!(!r.expected.contains(&e));
                    if matches!(before.meta_state(), MetaState::Fault | MetaState::Paused) {
                        prop_assert!(!allowed_kinds.contains(&EventKind::Go));
                    }
                }
            }
            if matches!(before.meta_state(), MetaState::Fault | MetaState::Paused | MetaState::Disabled)
                && matches!(e, Event::Go | Event::Home | Event::Primitive { .. })
            {
                prop_assert!(out.is_err());
            }
            // E-stop always reaches fault, motion stopped.
            if e == Event::EStop {
                prop_assert_eq!(s.meta_state(), MetaState::Fault);
                prop_assert!(s.running().is_none());
                prop_assert_eq!(out.as_ref().map(|t| t.command).ok(), Some(Command::Stop));
            }
            // Nothing runs unless enabled or paused; fault and disabled hold no motion.
            if s.running().is_some() {
                prop_assert!(matches!(s.meta_state(), MetaState::Enabled | MetaState::Paused));
            }
            // A running primitive is always the next one of the current stitch.
            if let Some(Activity::Primitive { kind, stitch }) = s.running() {
                prop_assert_eq!(kind, s.next_primitive());
                prop_assert_eq!(Some(stitch), s.stitch());
            }
            // The needle is held by at most one arm, consistent with where the stitch is.
            prop_assert_eq!((s.needle_holder(), s.needle_in_tissue()), expected_holder(s.next_primitive()));
            prop_assert!(s.completed_stitches() <= s.total_stitches());
            prop_assert_eq!(s.phase() == Phase::Done, s.done() && s.running() != Some(Activity::Homing));
            prop_assert!(!s.auto() || s.running().is_some());
            prop_assert!(!s.estop_latched() || s.meta_state() == MetaState::Fault);
        }
        prop_assert_eq!(t.log(), t2.log());
    }
}
