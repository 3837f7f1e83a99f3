//! Rehearsal: plan every primitive of every stitch exactly as a run plans them at Go, and
//! report what would fail.
//!
//! A run homes, then plans each primitive from where the last one ended (the supervisor uses
//! the arms as they settled; the rehearsal uses the planned end, which the loop's success
//! check keeps within 0.05 rad of it). The rehearsal does the same, with the same
//! [`MotionPlanner`] and settings, and checks each planned motion as the run's validation does:
//! every sample inside the joint limits, every interval inside the velocity limits, and (when
//! a [`MotionCheck`] is given, e.g. the cell's collision clearance) every sample and the
//! joint-space path between samples clear of the other arm and the cell.
//!
//! After a failure the run would stop; the rehearsal goes on with the next stitch planned from
//! home, so that one report names every stitch that fails, and for each the first primitive
//! that fails and why.

use crate::error::{Error, Result};
use crate::motion::{ArmsState, MotionPlan, MotionPlanner, MotionSettings};
use crate::plan::{Arm, Plan};
use crate::task::PrimitiveKind;
use crate::validate::{Code, Diagnostic};

/// A check of every planned sample beyond the joint and velocity limits (the cell's collision
/// clearance, for one). Called with both arms' joints of one sample (or of a point between
/// two samples).
pub trait MotionCheck {
    /// `Ok` when the sample is acceptable, else the finding's code and message.
    ///
    /// `kind` is the primitive being planned (policies differ, e.g. the jaws may touch during
    /// a handover).
    fn check(
        &mut self,
        kind: PrimitiveKind,
        q_primary: &[f64],
        q_secondary: &[f64],
    ) -> std::result::Result<(), (Code, String)>;

    /// Largest joint change (rad, any joint) between two checked points of a joint-space
    /// path; intervals of the plan with larger steps are subdivided.
    fn max_step_rad(&self) -> f64 {
        0.02
    }
}

/// What the rehearsal found.
#[derive(Debug, Clone, PartialEq)]
pub struct Rehearsal {
    /// One finding per failing stitch (its first failing primitive), in stitch order.
    pub diagnostics: Vec<Diagnostic>,
    /// Primitives planned without a finding.
    pub planned: usize,
    /// Samples checked (limits, velocity and the [`MotionCheck`]).
    pub samples: usize,
}

/// The JSON field of a motion finding: `motion.<primitive>`.
fn motion_field(kind: PrimitiveKind) -> String {
    format!("motion.{}", kind.as_str())
}

/// Checks one planned motion: limits, velocity, and `extra` along the path.
fn check_motion(
    robot: &suture_kinematics::Robot,
    kind: PrimitiveKind,
    m: &MotionPlan,
    extra: &mut Option<&mut dyn MotionCheck>,
    samples: &mut usize,
) -> std::result::Result<(), (Code, String)> {
    let dof = m.dof;
    let mut dq = vec![0.0; dof];
    let mut qa = vec![0.0; dof];
    let mut qb = vec![0.0; dof];
    for k in 0..m.len() {
        for arm in Arm::ALL {
            if let Err(e) = robot.check_limits(m.q(arm, k)) {
                return Err((
                    Code::JointLimit,
                    format!("sample {k} of the {arm} arm: {e}"),
                ));
            }
        }
        if k > 0 {
            let dt = m.t_s[k] - m.t_s[k - 1];
            if dt.is_nan() || dt <= 0.0 {
                return Err((
                    Code::JointLimit,
                    format!("sample {k}: time does not advance"),
                ));
            }
            for arm in Arm::ALL {
                for ((d, a), b) in dq.iter_mut().zip(m.q(arm, k - 1)).zip(m.q(arm, k)) {
                    *d = (b - a) / dt;
                }
                if let Err(e) = robot.check_velocity(&dq) {
                    return Err((
                        Code::VelocityLimit,
                        format!("interval {k} of the {arm} arm: {e}"),
                    ));
                }
            }
        }
        let Some(check) = extra.as_deref_mut() else {
            *samples += 1;
            continue;
        };
        // The sample itself, and (for k > 0) the points between it and the previous one.
        let steps = if k == 0 {
            1
        } else {
            let mut worst = 0.0f64;
            for arm in Arm::ALL {
                for (a, b) in m.q(arm, k - 1).iter().zip(m.q(arm, k)) {
                    worst = worst.max((b - a).abs());
                }
            }
            ((worst / check.max_step_rad().max(1e-4)).ceil() as usize).max(1)
        };
        for j in 1..=steps {
            let s = j as f64 / steps as f64;
            let (p0, s0) = if k == 0 {
                (m.q(Arm::Primary, 0), m.q(Arm::Secondary, 0))
            } else {
                (m.q(Arm::Primary, k - 1), m.q(Arm::Secondary, k - 1))
            };
            let (p1, s1) = (m.q(Arm::Primary, k), m.q(Arm::Secondary, k));
            for i in 0..dof {
                qa[i] = p0[i] + (p1[i] - p0[i]) * s;
                qb[i] = s0[i] + (s1[i] - s0[i]) * s;
            }
            *samples += 1;
            check
                .check(kind, &qa, &qb)
                .map_err(|(code, msg)| (code, format!("sample {k}: {msg}")))?;
        }
    }
    Ok(())
}

/// Plans and checks every primitive of every stitch of `plan` as a run would (see the module
/// docs). `extra` adds a per-sample check (the cell's collision clearance).
///
/// # Errors
/// [`Error::Kinematics`] for an unknown robot; planning errors other than an unreachable
/// waypoint (a bug or a plan the geometric checks should have refused).
pub fn rehearse(
    plan: &Plan,
    settings: MotionSettings,
    mut extra: Option<&mut dyn MotionCheck>,
) -> Result<Rehearsal> {
    let mut mp = MotionPlanner::new(plan, settings)?;
    let robot = mp.cell_mut().robot().clone();
    let home: ArmsState = mp.home_state();
    let mut out = Rehearsal {
        diagnostics: Vec::new(),
        planned: 0,
        samples: 0,
    };
    let mut state = home.clone();
    for stitch in 0..plan.stitches.len() {
        for kind in PrimitiveKind::ALL {
            let finding = match mp.plan(kind, stitch, &state) {
                Ok(m) => match check_motion(&robot, kind, &m, &mut extra, &mut out.samples) {
                    Ok(()) => {
                        out.planned += 1;
                        state = MotionPlanner::end_state(&m);
                        None
                    }
                    Err((code, message)) => Some((code, message)),
                },
                Err(Error::Unreachable { arm, waypoint, .. }) => Some((
                    Code::Unreachable,
                    format!(
                        "waypoint {waypoint} of the {arm} arm has no IK solution inside the joint limits"
                    ),
                )),
                Err(Error::InvalidArgument { what, value }) => Some((
                    Code::BiteTooWide,
                    format!("the needle cannot make this stitch ({what} = {value})"),
                )),
                Err(e) => return Err(e),
            };
            if let Some((code, message)) = finding {
                out.diagnostics.push(Diagnostic::for_primitive(
                    stitch,
                    kind,
                    motion_field(kind),
                    code,
                    format!("{kind} of stitch {stitch}: {message}"),
                ));
                // The run would stop here; the next stitch is rehearsed from home.
                state = home.clone();
                break;
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_plan_rehearses_without_findings() {
        let plan = Plan::default_plan();
        let t = std::time::Instant::now();
        let r = rehearse(&plan, MotionSettings::default(), None).unwrap();
        eprintln!(
            "rehearsal: {} primitives, {} samples in {:?}",
            r.planned,
            r.samples,
            t.elapsed()
        );
        assert_eq!(r.diagnostics, vec![]);
        assert_eq!(r.planned, plan.stitches.len() * PrimitiveKind::ALL.len());
    }

    /// The failure a user met: every bite widened to 0.8 cm passes the pose checks but the
    /// insert cannot be planned. The rehearsal names the stitch and the primitive.
    #[test]
    fn a_wide_bite_fails_at_the_insert_it_cannot_plan() {
        let mut plan = Plan::default_plan();
        for s in &mut plan.stitches {
            let c = s.centre_cm();
            let d = [s.exit_cm[0] - c[0], s.exit_cm[1] - c[1]];
            let n = (d[0] * d[0] + d[1] * d[1]).sqrt();
            s.exit_cm = [c[0] + d[0] / n * 0.8, c[1] + d[1] / n * 0.8];
            s.insertion_cm = [c[0] - d[0] / n * 0.8, c[1] - d[1] / n * 0.8];
        }
        let r = rehearse(&plan, MotionSettings::default(), None).unwrap();
        assert!(!r.diagnostics.is_empty());
        for d in &r.diagnostics {
            assert!(d.stitch.is_some() && d.primitive.is_some(), "{d:?}");
            assert!(d.field.starts_with("motion."), "{d:?}");
        }
    }

    struct Refuse(PrimitiveKind);
    impl MotionCheck for Refuse {
        fn check(
            &mut self,
            kind: PrimitiveKind,
            _: &[f64],
            _: &[f64],
        ) -> std::result::Result<(), (Code, String)> {
            if kind == self.0 {
                Err((Code::Collision, "refused by the test".to_owned()))
            } else {
                Ok(())
            }
        }
    }

    #[test]
    fn a_motion_check_finding_names_each_stitch_and_primitive() {
        let mut plan = Plan::default_plan();
        plan.set_count(3).unwrap();
        let mut refuse = Refuse(PrimitiveKind::Handover);
        let r = rehearse(&plan, MotionSettings::default(), Some(&mut refuse)).unwrap();
        assert_eq!(r.diagnostics.len(), 3);
        for (i, d) in r.diagnostics.iter().enumerate() {
            assert_eq!(d.stitch, Some(i));
            assert_eq!(d.primitive, Some(PrimitiveKind::Handover));
            assert_eq!(d.code, Code::Collision);
            assert_eq!(d.field, "motion.handover");
        }
        // Approach .. pull-out of each stitch passed.
        assert_eq!(r.planned, 3 * 5);
    }
}
