//! Plan validation: per-stitch diagnostics with stable snake_case codes.

use serde::{Deserialize, Serialize};

use crate::geometry::StitchGeometry;
use crate::plan::{Plan, PointKind, Stitch};

/// Minimum distance between points of different stitches (cm): 3 mm.
pub const MIN_SPACING_CM: f64 = 0.3;

/// Why a plan (or one stitch of it) is not executable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum Code {
    /// A number is NaN or infinite.
    NotFinite,
    /// A size, scale or radius is zero or negative, or an angle out of its range.
    OutOfRange,
    /// The incision has zero length.
    DegenerateIncision,
    /// A point lies outside the tissue pad.
    OffTissue,
    /// A point lies on the incision line.
    OnIncision,
    /// Insertion and exit lie on the same side of the incision.
    SameSide,
    /// The stitch crosses the incision's line outside the incision.
    MissesIncision,
    /// Insertion and exit coincide.
    ZeroBite,
    /// The bite is wider than the needle's diameter: the needle cannot join the two points.
    BiteTooWide,
    /// The needle would pass deeper than the tissue is thick.
    TooDeep,
    /// The bite is too wide for the needle as the driver holds it: at the end of the insert
    /// (the tip driven the overshoot past the exit) the driver's jaw tip, its grasp point on the
    /// needle, would be inside the tissue.
    JawInTissue,
    /// Two stitches are closer than 3 mm.
    TooClose,
    /// The plan has no stitches.
    NoStitches,
    /// The cell names a robot the kinematics crate does not know.
    UnknownRobot,
    /// No IK solution inside the joint limits for a pose the stitch needs.
    Unreachable,
    /// The arm reaches the pose only near a singularity (mu < 0.015).
    NearSingular,
    /// The arm reaches the pose only near its joint limits or a singularity (H above the
    /// threshold).
    HighCost,
    /// A planned motion leaves the joint limits (or its time does not advance).
    JointLimit,
    /// A planned motion is faster than the joint velocity limits.
    VelocityLimit,
    /// A planned motion brings the arms closer to each other, or to the tissue pad or table,
    /// than the cell's clearance.
    Collision,
}

impl Code {
    /// The stable snake_case name (as in JSON).
    pub fn as_str(self) -> &'static str {
        match self {
            Code::NotFinite => "not_finite",
            Code::OutOfRange => "out_of_range",
            Code::DegenerateIncision => "degenerate_incision",
            Code::OffTissue => "off_tissue",
            Code::OnIncision => "on_incision",
            Code::SameSide => "same_side",
            Code::MissesIncision => "misses_incision",
            Code::ZeroBite => "zero_bite",
            Code::BiteTooWide => "bite_too_wide",
            Code::TooDeep => "too_deep",
            Code::JawInTissue => "jaw_in_tissue",
            Code::TooClose => "too_close",
            Code::NoStitches => "no_stitches",
            Code::UnknownRobot => "unknown_robot",
            Code::Unreachable => "unreachable",
            Code::NearSingular => "near_singular",
            Code::HighCost => "high_cost",
            Code::JointLimit => "joint_limit",
            Code::VelocityLimit => "velocity_limit",
            Code::Collision => "collision",
        }
    }
}

impl std::fmt::Display for Code {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One finding: which stitch (or `None` for the plan as a whole), which field, a stable code
/// and a readable message; for a motion that cannot be planned or fails its checks, which
/// primitive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Diagnostic {
    /// Stitch index, or `None` (JSON `null`) for plan-wide findings.
    #[cfg_attr(feature = "openapi", schema(required = true))]
    pub stitch: Option<usize>,
    /// The primitive whose planned motion fails (`null` for findings about the plan's
    /// geometry or key poses).
    #[serde(default)]
    #[cfg_attr(feature = "openapi", schema(required = true))]
    pub primitive: Option<crate::task::PrimitiveKind>,
    /// The JSON field concerned, e.g. `insertion_cm` or `tissue.width_cm`.
    pub field: String,
    /// Stable machine-readable code.
    pub code: Code,
    /// Human-readable explanation.
    pub message: String,
}

impl Diagnostic {
    pub(crate) fn new(
        stitch: Option<usize>,
        field: impl Into<String>,
        code: Code,
        message: impl Into<String>,
    ) -> Self {
        Self {
            stitch,
            primitive: None,
            field: field.into(),
            code,
            message: message.into(),
        }
    }

    pub(crate) fn for_primitive(
        stitch: usize,
        primitive: crate::task::PrimitiveKind,
        field: impl Into<String>,
        code: Code,
        message: impl Into<String>,
    ) -> Self {
        Self {
            primitive: Some(primitive),
            ..Self::new(Some(stitch), field, code, message)
        }
    }
}

/// The outcome of validating a plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Report {
    /// True when there are no diagnostics.
    pub valid: bool,
    /// All findings, plan-wide first, then by stitch.
    pub diagnostics: Vec<Diagnostic>,
}

impl Report {
    pub(crate) fn from_diagnostics(mut diagnostics: Vec<Diagnostic>) -> Self {
        // Stable order: plan-wide (None) first, then by stitch; ties keep insertion order.
        diagnostics.sort_by_key(|d| d.stitch.map_or(0, |s| s + 1));
        Self {
            valid: diagnostics.is_empty(),
            diagnostics,
        }
    }
}

/// Full validation with the default motion settings and the default cell clearance
/// ([`crate::ClearancePolicy`]): see [`validate_with`].
///
/// # Errors
/// As [`validate_with`].
pub fn validate(plan: &Plan, settings: crate::ReachSettings) -> crate::Result<Report> {
    validate_with(
        plan,
        settings,
        crate::MotionSettings::default(),
        Some(crate::ClearancePolicy::default()),
    )
}

/// Full validation: [`check_geometry`]; then, when nothing plan-wide is wrong,
/// [`crate::check_reachability`] of the key poses with `reach`; then the rehearsal
/// ([`crate::rehearse`]): every primitive of every stitch planned as a run plans it with
/// `motion`, each motion checked for limits, velocity and, with `clearance`, the cell's
/// collision clearance ([`crate::CellClearance`]) along its whole joint path. A stitch that
/// already has a finding gets no rehearsal finding on top.
///
/// # Errors
/// Kinematics input errors that the geometric checks did not already catch (none known).
pub fn validate_with(
    plan: &Plan,
    reach: crate::ReachSettings,
    motion: crate::MotionSettings,
    clearance: Option<crate::ClearancePolicy>,
) -> crate::Result<Report> {
    let mut diags = check_geometry(plan);
    if diags
        .iter()
        .all(|d| d.stitch.is_some() || d.code == Code::NoStitches)
    {
        let (found, cell) = crate::check_reachability(plan, reach)?;
        diags.extend(found);
        if cell.is_some() && !diags.iter().any(|d| d.stitch.is_none()) {
            let mut check = match clearance {
                Some(policy) => Some(crate::CellClearance::new(plan, policy)?),
                None => None,
            };
            let extra = check.as_mut().map(|c| c as &mut dyn crate::MotionCheck);
            let rehearsal = crate::rehearse(plan, motion, extra)?;
            let known: Vec<Option<usize>> = diags.iter().map(|d| d.stitch).collect();
            diags.extend(
                rehearsal
                    .diagnostics
                    .into_iter()
                    .filter(|d| !known.contains(&d.stitch)),
            );
        }
    }
    Ok(Report::from_diagnostics(diags))
}

fn field(kind: PointKind) -> &'static str {
    match kind {
        PointKind::Insertion => "insertion_cm",
        PointKind::Exit => "exit_cm",
    }
}

/// The geometric checks (no kinematics): finite numbers, sizes, points on the tissue, insertion
/// and exit on opposite sides of the incision and crossing it, a bite the needle can make
/// within the tissue's thickness, and 3 mm between stitches. Returns the diagnostics.
pub fn check_geometry(plan: &Plan) -> Vec<Diagnostic> {
    let mut out = Vec::new();
    let mut plan_ok = true;
    for (name, v) in plan.scalar_fields() {
        if !v.is_finite() {
            plan_ok = false;
            out.push(Diagnostic::new(
                None,
                name,
                Code::NotFinite,
                format!("{v} is not a finite number"),
            ));
        }
    }
    let positives = [
        ("tissue.width_cm", plan.tissue.width_cm),
        ("tissue.height_cm", plan.tissue.height_cm),
        ("tissue.thickness_mm", plan.tissue.thickness_mm),
        ("calibration.px_per_cm", plan.calibration.px_per_cm),
        ("needle.radius_m", plan.needle.radius_m),
        ("grid_cm", plan.grid_cm),
    ];
    for (name, v) in positives {
        if v.is_finite() && v <= 0.0 {
            plan_ok = false;
            out.push(Diagnostic::new(
                None,
                name,
                Code::OutOfRange,
                format!("must be positive, is {v}"),
            ));
        }
    }
    for (name, g) in [
        (
            "needle.primary_grasp.angle_rad",
            plan.needle.primary_grasp.angle_rad,
        ),
        (
            "needle.secondary_grasp.angle_rad",
            plan.needle.secondary_grasp.angle_rad,
        ),
    ] {
        if g.is_finite() && !(0.0..=std::f64::consts::PI).contains(&g) {
            out.push(Diagnostic::new(
                None,
                name,
                Code::OutOfRange,
                format!("a body angle on the semicircle must be in [0, pi], is {g}"),
            ));
        }
    }
    if plan.incision.length_cm() == 0.0 {
        plan_ok = false;
        out.push(Diagnostic::new(
            None,
            "incision",
            Code::DegenerateIncision,
            "start_cm and end_cm coincide",
        ));
    }
    if plan_ok {
        for (name, p) in [
            ("incision.start_cm", plan.incision.start_cm),
            ("incision.end_cm", plan.incision.end_cm),
        ] {
            if !plan.on_tissue(p) {
                out.push(Diagnostic::new(
                    None,
                    name,
                    Code::OffTissue,
                    format!(
                        "({}, {}) cm is outside the {} x {} cm tissue",
                        p[0], p[1], plan.tissue.width_cm, plan.tissue.height_cm
                    ),
                ));
            }
        }
    }
    if plan.stitches.is_empty() {
        out.push(Diagnostic::new(
            None,
            "stitches",
            Code::NoStitches,
            "the plan has no stitches",
        ));
    }
    let mut finite = vec![true; plan.stitches.len()];
    for (i, s) in plan.stitches.iter().enumerate() {
        for kind in [PointKind::Insertion, PointKind::Exit] {
            let p = s.point(kind);
            if !(p[0].is_finite() && p[1].is_finite()) {
                finite[i] = false;
                out.push(Diagnostic::new(
                    Some(i),
                    field(kind),
                    Code::NotFinite,
                    format!("{kind} point has a non-finite coordinate"),
                ));
            }
        }
        if finite[i] && plan_ok {
            check_stitch(plan, i, s, &mut out);
        }
    }
    // Spacing between stitches: every pair of points of different stitches.
    for i in 0..plan.stitches.len() {
        for j in (i + 1)..plan.stitches.len() {
            if !(finite[i] && finite[j]) {
                continue;
            }
            for ki in [PointKind::Insertion, PointKind::Exit] {
                for kj in [PointKind::Insertion, PointKind::Exit] {
                    let a = plan.stitches[i].point(ki);
                    let b = plan.stitches[j].point(kj);
                    let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
                    if d < MIN_SPACING_CM - 1e-9 {
                        out.push(Diagnostic::new(
                            Some(j),
                            field(kj),
                            Code::TooClose,
                            format!(
                                "{kj} point is {:.1} mm from the {ki} point of stitch {i} (minimum 3 mm)",
                                d * 10.0
                            ),
                        ));
                    }
                }
            }
        }
    }
    out
}

fn check_stitch(plan: &Plan, i: usize, s: &Stitch, out: &mut Vec<Diagnostic>) {
    let mut on = true;
    for kind in [PointKind::Insertion, PointKind::Exit] {
        let p = s.point(kind);
        if !plan.on_tissue(p) {
            on = false;
            out.push(Diagnostic::new(
                Some(i),
                field(kind),
                Code::OffTissue,
                format!(
                    "{kind} point ({}, {}) cm is outside the {} x {} cm tissue",
                    p[0], p[1], plan.tissue.width_cm, plan.tissue.height_cm
                ),
            ));
        }
    }
    let si = plan.incision.side(s.insertion_cm);
    let se = plan.incision.side(s.exit_cm);
    // Side values are cross products (cm^2) with the incision vector: scale to a distance.
    let len = plan.incision.length_cm();
    let tol = 1e-6 * len;
    if si.abs() <= tol {
        out.push(Diagnostic::new(
            Some(i),
            "insertion_cm",
            Code::OnIncision,
            "insertion point lies on the incision",
        ));
    }
    if se.abs() <= tol {
        out.push(Diagnostic::new(
            Some(i),
            "exit_cm",
            Code::OnIncision,
            "exit point lies on the incision",
        ));
    }
    if si.abs() > tol && se.abs() > tol {
        if si.signum() == se.signum() {
            out.push(Diagnostic::new(
                Some(i),
                "exit_cm",
                Code::SameSide,
                "insertion and exit points lie on the same side of the incision",
            ));
        } else {
            // Where the segment insertion -> exit crosses the incision's line.
            let w = si / (si - se);
            let c = [
                s.insertion_cm[0] + w * (s.exit_cm[0] - s.insertion_cm[0]),
                s.insertion_cm[1] + w * (s.exit_cm[1] - s.insertion_cm[1]),
            ];
            let t = plan.incision.project(c);
            if !(-1e-9..=1.0 + 1e-9).contains(&t) {
                out.push(Diagnostic::new(
                    Some(i),
                    "insertion_cm",
                    Code::MissesIncision,
                    format!(
                        "the stitch crosses the incision's line {:.1} cm beyond its end",
                        (if t < 0.0 { -t } else { t - 1.0 }) * len
                    ),
                ));
            }
        }
    }
    let bite_cm = s.bite_cm();
    let r_cm = plan.needle.radius_m * 100.0;
    if bite_cm == 0.0 {
        out.push(Diagnostic::new(
            Some(i),
            "exit_cm",
            Code::ZeroBite,
            "insertion and exit points coincide",
        ));
    } else if bite_cm > 2.0 * r_cm {
        out.push(Diagnostic::new(
            Some(i),
            "exit_cm",
            Code::BiteTooWide,
            format!(
                "insertion and exit are {:.1} mm apart; a needle of radius {:.1} mm spans at most {:.1} mm",
                bite_cm * 10.0,
                r_cm * 10.0,
                2.0 * r_cm * 10.0
            ),
        ));
    } else if on {
        // The needle's lowest point: r - sqrt(r^2 - (bite/2)^2) below the surface.
        let h = (r_cm * r_cm - bite_cm * bite_cm / 4.0).sqrt();
        let depth_mm = (r_cm - h) * 10.0;
        if depth_mm > plan.tissue.thickness_mm {
            out.push(Diagnostic::new(
                Some(i),
                "exit_cm",
                Code::TooDeep,
                format!(
                    "the needle would pass {depth_mm:.1} mm deep, the tissue is {:.1} mm thick",
                    plan.tissue.thickness_mm
                ),
            ));
        }
        if let Some(depth_m) = driver_depth_m(plan, s.insertion_cm, s.exit_cm)
            && depth_m > 0.0
        {
            let why = format!(
                "insertion and exit are {:.1} mm apart: at the end of the insert the {}'s jaw \
                 would be {:.1} mm inside the tissue",
                bite_cm * 10.0,
                plan.assignment.driver,
                depth_m * 1e3,
            );
            let limit = format!(
                "this needle, held at {:.0} deg with {:.0} deg overshoot, spans at most {:.1} mm \
                 with the jaw above it",
                plan.needle.primary_grasp.angle_rad.to_degrees(),
                plan.needle.overshoot_rad.to_degrees(),
                widest_bite_cm(plan) * 10.0
            );
            out.push(Diagnostic::new(
                Some(i),
                "exit_cm",
                Code::JawInTissue,
                format!("{why}; {limit}"),
            ));
        }
    }
}

/// How far (m) the driver's jaw tip (its grasp point on the wire) goes below the tissue surface
/// while the insert turns the needle from the tip at the insertion point to the exit plus the
/// overshoot (the motion the planner plans); 0 when it stays above, `None` for a stitch the
/// needle cannot make. The simulated cell pushes a tip under the surface back out (a spring),
/// which moves the needle off the pose the receiver's tip grasp is planned for: a plan whose
/// jaw enters the tissue does not run.
pub fn driver_depth_m(plan: &Plan, insertion_cm: [f64; 2], exit_cm: [f64; 2]) -> Option<f64> {
    let g = StitchGeometry::new(plan, insertion_cm, exit_cm)?;
    let phi = plan.needle.primary_grasp.angle_rad;
    let end = g.exit_rad + plan.needle.overshoot_rad;
    let surface = g.insertion_m.z;
    // The grasp point's height is h + r sin(phi + theta) (see `StitchGeometry`): sampled
    // finely along the turn, both ends included.
    const SAMPLES: usize = 256;
    let lowest = (0..=SAMPLES)
        .map(|k| g.enter_rad + (end - g.enter_rad) * k as f64 / SAMPLES as f64)
        .map(|t| g.wire_point(t, phi).z)
        .fold(f64::INFINITY, f64::min);
    // Rounding of a grasp point on the surface is not a finding.
    Some((surface - lowest - 1e-9).max(0.0))
}

/// The widest bite (cm) whose insert keeps the driver's jaw above the tissue (bisection on
/// [`driver_depth_m`], which grows with the bite), for the plan's needle, grasp and overshoot:
/// the widest stitch (insertion to exit) a plan of this needle can have.
pub fn widest_bite_cm(plan: &Plan) -> f64 {
    // The depth depends on the bite's length only, not on where or which way it lies.
    let at = |d: f64| driver_depth_m(plan, [0.0, 0.0], [d, 0.0]);
    let (mut lo, mut hi) = (0.0, 2.0 * plan.needle.radius_m * 100.0);
    for _ in 0..50 {
        let mid = 0.5 * (lo + hi);
        match at(mid) {
            Some(depth) if depth <= 0.0 => lo = mid,
            _ => hi = mid,
        }
    }
    lo
}

#[cfg(test)]
mod tests {
    use super::*;

    fn codes(p: &Plan) -> Vec<(Option<usize>, String, Code)> {
        check_geometry(p)
            .into_iter()
            .map(|d| (d.stitch, d.field, d.code))
            .collect()
    }

    /// The driver's grasp point at body angle `phi` is at height `h + r sin(phi + theta)`
    /// (`h = r sin(alpha)`, bite `d = 2 r cos(alpha)`); at the insert's end, `theta = pi -
    /// alpha + overshoot`, it is `r (sin(alpha) - sin(phi + overshoot - alpha))`, the lowest
    /// of the turn while `phi + overshoot - alpha <= pi / 2`: below the surface exactly when
    /// `alpha < (phi + overshoot) / 2`, i.e. for bites wider than `2 r cos((phi + overshoot) / 2)`
    /// (14.72 mm for the default 8.5 mm needle held at 30 deg with 30 deg overshoot).
    #[test]
    fn the_drivers_jaw_depth_matches_the_closed_form() {
        let p = Plan::default_plan();
        let r = p.needle.radius_m;
        let (phi, o) = (p.needle.primary_grasp.angle_rad, p.needle.overshoot_rad);
        for k in 1..=40 {
            let d_m = 2.0 * r * k as f64 / 40.0;
            let alpha = (d_m / (2.0 * r)).acos();
            let expect = (-r * (alpha.sin() - (phi + o - alpha).sin())).max(0.0);
            let got = driver_depth_m(&p, [3.0, 2.0], [3.0 + 100.0 * d_m, 2.0]).unwrap();
            assert!((got - expect).abs() < 1e-7, "d {d_m}: {got} vs {expect}");
        }
        let widest_cm = 200.0 * r * ((phi + o) / 2.0).cos();
        assert!((widest_cm - 1.4722).abs() < 1e-4, "{widest_cm}");
        assert!((widest_bite_cm(&p) - widest_cm).abs() < 1e-6);
        // Nothing for a bite the needle cannot make at all.
        assert_eq!(driver_depth_m(&p, [3.0, 2.0], [4.8, 2.0]), None);
    }

    /// Stitch 2 of random plan 5119 (`suture plan random --seed 5119 --bite-max 0.85`): a
    /// 16.7 mm bite validated, then its pull-out failed in the simulated cell (the needle held
    /// by nothing): at the insert's end the primary's jaw was 4.7 mm inside the tissue, the
    /// tissue's spring pushed the tip and needle off the planned pose and the secondary's jaw
    /// closed beside the needle. Validation now refuses the stitch, with the reason.
    #[test]
    fn a_bite_that_pushes_the_drivers_jaw_into_the_tissue_is_refused() {
        let mut p = Plan::default_plan();
        p.stitches.truncate(1);
        p.incision.start_cm = [8.17472863359588, 6.986454262379806];
        p.incision.end_cm = [9.4810387489926, 0.9102875309001943];
        p.stitches[0].insertion_cm = [9.526080703122176, 4.696271475534525];
        p.stitches[0].exit_cm = [7.881356135314934, 4.422435290306927];
        let found = check_geometry(&p);
        assert_eq!(
            found.iter().map(|d| d.code).collect::<Vec<_>>(),
            vec![Code::JawInTissue],
            "{found:?}"
        );
        let m = &found[0].message;
        assert!(
            m.contains("16.7 mm apart") && m.contains("4.7 mm inside") && m.contains("14.7 mm"),
            "{m}"
        );
        // The same stitch shortened to 14.5 mm about its midpoint is fine.
        p.stitches[0].insertion_cm = [9.41884, 4.67840];
        p.stitches[0].exit_cm = [7.98860, 4.44030];
        assert!((p.stitches[0].bite_cm() - 1.45).abs() < 1e-4);
        assert_eq!(codes(&p), vec![]);
    }

    #[test]
    fn default_is_geometrically_valid() {
        assert_eq!(codes(&Plan::default_plan()), vec![]);
    }

    // Table: (edit, expected findings), each computed by hand from the default geometry
    // (incision y = 4 from x = 1 to 11, insertions at y = 4.5, exits at 3.5, x = 1.5 + i).
    #[test]
    fn geometry_table() {
        type Edit = fn(&mut Plan);
        type Case = (&'static str, Edit, Vec<(Option<usize>, &'static str, Code)>);
        let cases: Vec<Case> = vec![
            (
                "nan",
                |p| p.stitches[2].insertion_cm[0] = f64::NAN,
                vec![(Some(2), "insertion_cm", Code::NotFinite)],
            ),
            (
                "off",
                |p| p.tissue.width_cm = 10.4,
                vec![
                    (None, "incision.end_cm", Code::OffTissue),
                    (Some(9), "insertion_cm", Code::OffTissue),
                    (Some(9), "exit_cm", Code::OffTissue),
                ],
            ),
            (
                "same side",
                |p| p.stitches[3].exit_cm = [4.5, 4.8],
                vec![(Some(3), "exit_cm", Code::SameSide)],
            ),
            (
                "on line",
                |p| p.stitches[3].exit_cm = [4.5, 4.0],
                vec![(Some(3), "exit_cm", Code::OnIncision)],
            ),
            (
                "misses",
                |p| {
                    p.stitches[9].insertion_cm = [11.8, 4.5];
                    p.stitches[9].exit_cm = [11.8, 3.5];
                },
                vec![(Some(9), "insertion_cm", Code::MissesIncision)],
            ),
            // 2.5 mm between the insertions of stitches 4 and 5 (and between their exits).
            (
                "close",
                |p| {
                    p.stitches[5].insertion_cm = [5.75, 4.5];
                    p.stitches[5].exit_cm = [5.75, 3.5];
                },
                vec![
                    (Some(5), "insertion_cm", Code::TooClose),
                    (Some(5), "exit_cm", Code::TooClose),
                ],
            ),
            // 3 mm exactly is allowed.
            (
                "3mm ok",
                |p| {
                    p.stitches[5].insertion_cm = [5.8, 4.5];
                    p.stitches[5].exit_cm = [5.8, 3.5];
                },
                vec![],
            ),
            (
                "wide",
                |p| p.stitches[1].exit_cm = [2.5, 2.0],
                vec![(Some(1), "exit_cm", Code::BiteTooWide)],
            ),
            (
                "zero",
                |p| p.stitches[1].exit_cm = p.stitches[1].insertion_cm,
                vec![
                    (Some(1), "exit_cm", Code::SameSide),
                    (Some(1), "exit_cm", Code::ZeroBite),
                ],
            ),
            // Bite 16 mm with r = 8.5 mm: depth = 8.5 - sqrt(72.25 - 64) = 5.63 mm > 5 mm; wider
            // than 14.72 mm, so the driver's jaw enters the tissue too (see below).
            (
                "deep",
                |p| {
                    p.tissue.thickness_mm = 5.0;
                    p.stitches[1].insertion_cm = [2.5, 4.8];
                    p.stitches[1].exit_cm = [2.5, 3.2];
                },
                vec![
                    (Some(1), "exit_cm", Code::TooDeep),
                    (Some(1), "exit_cm", Code::JawInTissue),
                ],
            ),
            // Bite 14 mm, 8.5 - sqrt(72.25 - 49) = 3.68 mm deep: too deep for 3 mm of tissue;
            // the jaw stays above it.
            (
                "deep, jaw above",
                |p| {
                    p.tissue.thickness_mm = 3.0;
                    p.stitches[1].insertion_cm = [2.5, 4.7];
                    p.stitches[1].exit_cm = [2.5, 3.3];
                },
                vec![(Some(1), "exit_cm", Code::TooDeep)],
            ),
            (
                "width",
                |p| p.tissue.width_cm = -1.0,
                vec![(None, "tissue.width_cm", Code::OutOfRange)],
            ),
            (
                "yaw nan",
                |p| p.calibration.yaw_rad = f64::INFINITY,
                vec![(None, "calibration.yaw_rad", Code::NotFinite)],
            ),
            (
                "incision",
                |p| p.incision.end_cm = p.incision.start_cm,
                vec![(None, "incision", Code::DegenerateIncision)],
            ),
            (
                "empty",
                |p| p.stitches.clear(),
                vec![(None, "stitches", Code::NoStitches)],
            ),
        ];
        for (name, edit, want) in cases {
            let mut p = Plan::default_plan();
            edit(&mut p);
            let want: Vec<_> = want
                .into_iter()
                .map(|(s, f, c)| (s, f.to_owned(), c))
                .collect();
            assert_eq!(codes(&p), want, "case {name}");
        }
    }

    #[test]
    fn codes_serialize_snake_case() {
        let d = Diagnostic::new(Some(1), "exit_cm", Code::TooClose, "m");
        let v = serde_json::to_value(&d).unwrap();
        assert_eq!(
            v,
            serde_json::json!({"stitch": 1, "primitive": null, "field": "exit_cm", "code": "too_close", "message": "m"})
        );
        for c in [
            Code::NotFinite,
            Code::MissesIncision,
            Code::HighCost,
            Code::NearSingular,
            Code::JawInTissue,
        ] {
            assert_eq!(
                serde_json::to_value(c).unwrap(),
                serde_json::Value::String(c.as_str().to_owned())
            );
        }
    }
}
