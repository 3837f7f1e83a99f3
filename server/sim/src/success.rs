//! The success criteria of a primitive: what the supervisor (and demonstration generation)
//! asks after the arms settled, before the task hears `primitive_succeeded`.
//!
//! - every backend: both arms settled within [`SUCCESS_TOLERANCE_RAD`] of the reference's end
//!   ([`settled_check`], from the loop's `LoopEvent::Completed`);
//! - a backend with a [`suture_control::Scene`]: the world did the primitive's job
//!   ([`world_check`], from the [`WorldCheck`] taken in the tick the arms settled):
//!   - grasp: the needle is attached to the driver's jaw;
//!   - insert: the tip entered within [`ENTRY_TOLERANCE_M`] of the planned insertion point and
//!     left within it of the planned exit point, the driver still holding the needle;
//!   - localize_tip: the tip was imaged (visible, i.e. out of the tissue);
//!   - pull_out: the receiver holds the needle by its tip half and the needle is clear of the
//!     tissue;
//!   - handover: the driver holds the needle, the receiver does not;
//!   - knot: the thread's head made at least `knot_loops - 0.25` loops around the receiver's
//!     jaw and, after the receiver took the free end, the ends were pulled [`KNOT_PULL_M`]
//!     apart.
//!
//! A failure is a [`CheckFailed`] whose text is the run's `last_error`.

use suture_control::{ARMS, TipImage, WorldCheck};
use suture_planner::{Activity, Arm, MotionSettings, Plan, PrimitiveKind};

/// Largest joint distance (rad) of a settled arm from the reference's end.
pub const SUCCESS_TOLERANCE_RAD: f64 = 0.05;
/// Insert: largest distance of the measured entry (exit) point from the planned insertion
/// (exit) point (m).
pub const ENTRY_TOLERANCE_M: f64 = 2e-3;
/// Knot: how far the thread ends must be pulled apart after the free end is taken (m).
pub const KNOT_PULL_M: f64 = 0.01;

/// What the world measured for one stitch (world frame, m); the supervisor's
/// `stitch_results` on the wire (`GET /api/v1/task`).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct StitchMeasurements {
    /// Where the tip entered the tissue.
    pub entry_m: Option<[f64; 3]>,
    /// Where it left it.
    pub exit_m: Option<[f64; 3]>,
    /// Distance of the entry from the planned insertion point.
    pub entry_error_m: Option<f64>,
    /// Distance of the exit from the planned exit point.
    pub exit_error_m: Option<f64>,
    /// The imaged tip (localize_tip).
    pub imaged_tip_m: Option<[f64; 3]>,
    /// Distance of the imaged tip from the true tip.
    pub imaging_error_m: Option<f64>,
    /// Loops of the knot around the other jaw.
    pub knot_loops: Option<f64>,
    /// How far the knot was pulled (m).
    pub knot_pull_m: Option<f64>,
}

/// A primitive that did not do its job.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CheckFailed {
    /// An arm settled too far from the reference's end.
    #[error(
        "success check failed: the {arm} arm settled {error_rad:.4} rad from the reference's end (tolerance {tolerance})",
        tolerance = SUCCESS_TOLERANCE_RAD
    )]
    NotSettled {
        /// The arm.
        arm: Arm,
        /// Its joint distance from the reference's end (rad; NaN when unknown).
        error_rad: f64,
    },
    /// The world says the primitive did not do its job.
    #[error("success check failed ({primitive}): {miss}")]
    World {
        /// The primitive.
        primitive: PrimitiveKind,
        /// What the world shows.
        miss: WorldMiss,
    },
}

/// What the world shows after a primitive that failed its check (arms by role).
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum WorldMiss {
    /// Grasp: the jaw closed on nothing.
    NeedleNotTaken {
        /// The driver.
        jaw: Arm,
        /// Who holds the needle instead.
        holder: Option<Arm>,
    },
    /// Insert: the driver's jaw no longer holds the needle.
    NeedleLost {
        /// The driver.
        jaw: Arm,
        /// Who holds it instead.
        holder: Option<Arm>,
    },
    /// Insert: the tip entered or left the tissue too far from the planned points (`None`: it
    /// did not).
    OffThePoints {
        /// Distance of the entry from the insertion point (m).
        entry_error_m: Option<f64>,
        /// Distance of the exit from the exit point (m).
        exit_error_m: Option<f64>,
    },
    /// Localize tip: the image found the tip inside the tissue.
    TipNotVisible,
    /// Localize tip: no image was taken.
    NoTipImage,
    /// Pull-out, handover: the needle is not held by `by` alone.
    NotHeldAlone {
        /// Who holds it.
        holder: Option<Arm>,
        /// Who should, alone.
        by: Arm,
    },
    /// Pull-out: the receiver holds the needle by its tail half.
    HeldByTheTail {
        /// The receiver.
        jaw: Arm,
        /// Its grasp point's body angle on the wire (rad; 0 tail, pi tip).
        angle_rad: f64,
    },
    /// Pull-out: some of the wire is still in the tissue.
    StillInTissue,
    /// Knot: too few loops about the receiver's jaw.
    TooFewLoops {
        /// Loops made.
        loops: f64,
        /// Loops needed.
        needed: f64,
        /// The receiver.
        about: Arm,
    },
    /// Knot: the ends were not pulled apart far enough.
    NotPulled {
        /// How far they were (m).
        pull_m: f64,
    },
}

impl std::fmt::Display for WorldMiss {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let held = |h: &Option<Arm>| h.map_or("nothing", Arm::as_str);
        let mm = |e: &Option<f64>| e.map_or("none".to_owned(), |e| format!("{:.2} mm", e * 1e3));
        match self {
            WorldMiss::NeedleNotTaken { jaw, holder } => write!(
                f,
                "the {jaw} jaw closed without the needle (the needle is held by {})",
                held(holder)
            ),
            WorldMiss::NeedleLost { jaw, holder } => {
                write!(
                    f,
                    "the {jaw} jaw lost the needle (held by {})",
                    held(holder)
                )
            }
            WorldMiss::OffThePoints {
                entry_error_m,
                exit_error_m,
            } => write!(
                f,
                "the tip entered {} and left {} from the planned points (tolerance {} mm)",
                mm(entry_error_m),
                mm(exit_error_m),
                ENTRY_TOLERANCE_M * 1e3
            ),
            WorldMiss::TipNotVisible => {
                f.write_str("the needle tip is inside the tissue, not visible")
            }
            WorldMiss::NoTipImage => f.write_str("no image of the needle tip"),
            WorldMiss::NotHeldAlone { holder, by } => write!(
                f,
                "the needle is held by {}, not the {by} alone",
                held(holder)
            ),
            WorldMiss::HeldByTheTail { jaw, angle_rad } => write!(
                f,
                "the {jaw} holds the needle at {:.0} deg, not by its tip half",
                angle_rad.to_degrees()
            ),
            WorldMiss::StillInTissue => f.write_str("the needle is still in the tissue"),
            WorldMiss::TooFewLoops {
                loops,
                needed,
                about,
            } => write!(
                f,
                "the thread made {loops:.2} loops around the {about} jaw, {needed} needed"
            ),
            WorldMiss::NotPulled { pull_m } => write!(
                f,
                "the knot was pulled {:.1} mm, {} mm needed",
                pull_m * 1e3,
                KNOT_PULL_M * 1e3
            ),
        }
    }
}

/// The joint part of the success check: both arms settled within [`SUCCESS_TOLERANCE_RAD`] of
/// the reference's end (`errors`: measured by the loop in the tick it settled, per arm).
///
/// # Errors
/// [`CheckFailed::NotSettled`] with the first arm that did not.
pub fn settled_check(errors: &[f64; ARMS]) -> Result<(), CheckFailed> {
    for (arm, d) in Arm::ALL.into_iter().zip(errors) {
        if d.is_nan() || *d > SUCCESS_TOLERANCE_RAD {
            return Err(CheckFailed::NotSettled { arm, error_rad: *d });
        }
    }
    Ok(())
}

/// The world part of the success check (see the module docs) of `activity` under `plan`;
/// records the stitch's measurements in `results`. `image` is the localisation's image.
/// Backends without a world (`None`) pass, and so does homing.
///
/// # Errors
/// [`CheckFailed::World`]: what the world shows instead.
pub fn world_check(
    activity: Activity,
    world: Option<&WorldCheck>,
    plan: &Plan,
    settings: &MotionSettings,
    image: Option<&TipImage>,
    results: &mut [StitchMeasurements],
) -> Result<(), CheckFailed> {
    let Activity::Primitive { kind, stitch } = activity else {
        return Ok(());
    };
    let Some(w) = world else { return Ok(()) };
    let (driver, receiver) = (plan.assignment.driver, plan.assignment.receiver);
    let (d, r) = (driver.index(), receiver.index());
    let holder = w.holder.and_then(|a| Arm::ALL.get(a).copied());
    let fail = |miss: WorldMiss| {
        Err(CheckFailed::World {
            primitive: kind,
            miss,
        })
    };
    let planned = plan
        .stitches
        .get(stitch)
        .map(|s| (plan.to_world(s.insertion_cm), plan.to_world(s.exit_cm)));
    let result = results.get_mut(stitch);
    let dist = |a: [f64; 3], b: &nalgebra::Point3<f64>| (nalgebra::Point3::from(a) - b).norm();
    match kind {
        PrimitiveKind::Approach => Ok(()),
        PrimitiveKind::Grasp if w.held_by[d] => Ok(()),
        PrimitiveKind::Grasp => fail(WorldMiss::NeedleNotTaken {
            jaw: driver,
            holder,
        }),
        PrimitiveKind::Insert => {
            let Some((ins, exit)) = planned else {
                return Ok(());
            };
            let entry_err = w.entry_m.map(|e| dist(e, &ins));
            let exit_err = w.exit_m.map(|e| dist(e, &exit));
            if let Some(r) = result {
                r.entry_m = w.entry_m;
                r.exit_m = w.exit_m;
                r.entry_error_m = entry_err;
                r.exit_error_m = exit_err;
            }
            match (entry_err, exit_err) {
                _ if !w.held_by[d] => fail(WorldMiss::NeedleLost {
                    jaw: driver,
                    holder,
                }),
                (Some(e), Some(x)) if e <= ENTRY_TOLERANCE_M && x <= ENTRY_TOLERANCE_M => Ok(()),
                (entry_error_m, exit_error_m) => fail(WorldMiss::OffThePoints {
                    entry_error_m,
                    exit_error_m,
                }),
            }
        }
        PrimitiveKind::LocalizeTip => match image.copied() {
            Some(TipImage {
                measured_m: Some(m),
                true_m,
            }) => {
                if let Some(r) = result {
                    r.imaged_tip_m = Some(m);
                    r.imaging_error_m = Some(dist(m, &nalgebra::Point3::from(true_m)));
                }
                Ok(())
            }
            Some(_) => fail(WorldMiss::TipNotVisible),
            None => fail(WorldMiss::NoTipImage),
        },
        PrimitiveKind::PullOut => {
            if w.holder != Some(r) || w.held_by[d] {
                fail(WorldMiss::NotHeldAlone {
                    holder,
                    by: receiver,
                })
            } else if w.grasp_angle_rad[r] < std::f64::consts::FRAC_PI_2 {
                fail(WorldMiss::HeldByTheTail {
                    jaw: receiver,
                    angle_rad: w.grasp_angle_rad[r],
                })
            } else if w.needle_in_tissue {
                fail(WorldMiss::StillInTissue)
            } else {
                Ok(())
            }
        }
        PrimitiveKind::Handover => {
            if w.holder == Some(d) && !w.held_by[r] {
                Ok(())
            } else {
                fail(WorldMiss::NotHeldAlone { holder, by: driver })
            }
        }
        PrimitiveKind::Knot => {
            if let Some(r) = result {
                r.knot_loops = Some(w.thread_loops);
                r.knot_pull_m = Some(w.knot_pull_m);
            }
            let needed = settings.knot_loops.max(1) as f64 - 0.25;
            if w.thread_loops < needed {
                fail(WorldMiss::TooFewLoops {
                    loops: w.thread_loops,
                    needed,
                    about: receiver,
                })
            } else if w.knot_pull_m < KNOT_PULL_M {
                fail(WorldMiss::NotPulled {
                    pull_m: w.knot_pull_m,
                })
            } else {
                Ok(())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(kind: PrimitiveKind, w: &WorldCheck, image: Option<&TipImage>) -> Result<(), String> {
        let plan = Plan::default_plan();
        let mut results = vec![StitchMeasurements::default(); plan.stitches.len()];
        world_check(
            Activity::Primitive { kind, stitch: 3 },
            Some(w),
            &plan,
            &MotionSettings::default(),
            image,
            &mut results,
        )
        .map_err(|e| e.to_string())
    }

    fn world() -> WorldCheck {
        WorldCheck {
            needles_loaded: 1,
            ..WorldCheck::default()
        }
    }

    #[test]
    fn world_checks_pass_and_fail_with_a_reason() {
        let plan = Plan::default_plan();
        let s = plan.stitches[3];
        let (i, e) = (plan.to_world(s.insertion_cm), plan.to_world(s.exit_cm));
        // Grasp: only with the needle on the driver's jaw.
        let mut w = world();
        let err = check(PrimitiveKind::Grasp, &w, None).unwrap_err();
        assert_eq!(
            err,
            "success check failed (grasp): the primary jaw closed without the needle (the needle is held by nothing)"
        );
        w.held_by = [true, false];
        w.holder = Some(0);
        check(PrimitiveKind::Grasp, &w, None).unwrap();
        // Insert: entry 1.9 mm off passes, 2.1 mm fails; a missing exit fails.
        w.entry_m = Some([i.x + 0.0019, i.y, i.z]);
        w.exit_m = Some([e.x, e.y, e.z]);
        check(PrimitiveKind::Insert, &w, None).unwrap();
        w.entry_m = Some([i.x + 0.0021, i.y, i.z]);
        let err = check(PrimitiveKind::Insert, &w, None).unwrap_err();
        assert_eq!(
            err,
            "success check failed (insert): the tip entered 2.10 mm and left 0.00 mm from the planned points (tolerance 2 mm)"
        );
        w.entry_m = Some([i.x, i.y, i.z]);
        w.exit_m = None;
        assert!(check(PrimitiveKind::Insert, &w, None).is_err());
        // Localisation: an image of a visible tip.
        let hidden = TipImage {
            measured_m: None,
            true_m: [0.0; 3],
        };
        assert!(check(PrimitiveKind::LocalizeTip, &w, Some(&hidden)).is_err());
        assert!(check(PrimitiveKind::LocalizeTip, &w, None).is_err());
        let seen = TipImage {
            measured_m: Some([0.0; 3]),
            true_m: [0.0; 3],
        };
        check(PrimitiveKind::LocalizeTip, &w, Some(&seen)).unwrap();
        // Pull-out: the receiver alone, by the tip half, needle out of the tissue.
        w.held_by = [false, true];
        w.holder = Some(1);
        w.grasp_angle_rad = [0.5, 2.8];
        check(PrimitiveKind::PullOut, &w, None).unwrap();
        w.needle_in_tissue = true;
        assert!(check(PrimitiveKind::PullOut, &w, None).is_err());
        w.needle_in_tissue = false;
        w.grasp_angle_rad[1] = 0.5;
        let err = check(PrimitiveKind::PullOut, &w, None).unwrap_err();
        assert_eq!(
            err,
            "success check failed (pull_out): the secondary holds the needle at 29 deg, not by its tip half"
        );
        // Handover: back with the driver alone.
        let err = check(PrimitiveKind::Handover, &w, None).unwrap_err();
        assert_eq!(
            err,
            "success check failed (handover): the needle is held by secondary, not the primary alone"
        );
        w.held_by = [true, false];
        w.holder = Some(0);
        check(PrimitiveKind::Handover, &w, None).unwrap();
        // Knot: 2 loops (1.75 with the margin) and a 1 cm pull.
        w.thread_loops = 1.6;
        w.knot_pull_m = 0.02;
        let err = check(PrimitiveKind::Knot, &w, None).unwrap_err();
        assert_eq!(
            err,
            "success check failed (knot): the thread made 1.60 loops around the secondary jaw, 1.75 needed"
        );
        w.thread_loops = 1.9;
        check(PrimitiveKind::Knot, &w, None).unwrap();
        w.knot_pull_m = 0.005;
        let err = check(PrimitiveKind::Knot, &w, None).unwrap_err();
        assert_eq!(
            err,
            "success check failed (knot): the knot was pulled 5.0 mm, 10 mm needed"
        );
    }

    /// The joint check names the first arm outside the tolerance; NaN (unknown) fails.
    #[test]
    fn an_arm_that_settled_off_the_reference_fails_by_name() {
        settled_check(&[0.01, 0.05]).unwrap();
        let err = settled_check(&[0.01, 0.0612]).unwrap_err().to_string();
        assert_eq!(
            err,
            "success check failed: the secondary arm settled 0.0612 rad from the reference's end (tolerance 0.05)"
        );
        assert!(settled_check(&[f64::NAN, 0.0]).is_err());
    }
}
