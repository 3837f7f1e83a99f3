//! Evaluation of a model on held-out demonstrations.

use std::time::Instant;

use suture_kinematics::Robot;

use crate::{Dataset, Error, Result, Space, TrajectoryModel};

/// Errors of one model on one held-out dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalReport {
    /// Primitive.
    pub primitive: String,
    /// Arm.
    pub arm: String,
    /// Backend name (`torchscript`, `promp`, `dmp`).
    pub backend: &'static str,
    /// Trainer recorded in the manifest.
    pub trainer: String,
    /// Held-out demonstrations evaluated.
    pub episodes: usize,
    /// Joint RMSE over all frames and joints, radians; for a task-space model, over its 9
    /// channels (metres and the rotation's unit-vector components).
    pub joint_rmse_rad: f64,
    /// Tool-tip position RMSE over all frames, metres: FK of generated vs demonstrated joints,
    /// or, for a task-space model, the predicted vs demonstrated tip position in its frame.
    pub tip_rmse_m: Option<f64>,
    /// Mean tip distance at t = 1, metres.
    pub endpoint_tip_m: Option<f64>,
    /// Mean joint-space distance (Euclidean) at t = 1, radians.
    pub endpoint_joint_rad: f64,
    /// Mean wall time of one generation at the demonstrations' times, milliseconds.
    pub generation_ms: f64,
    /// Wall time of a 4000-step generation (4 s at 1 kHz), median of 5, milliseconds.
    pub generation_4000_ms: f64,
}

/// The built-in robot for a number of joints: 10 `panda-wrist`, 9 `ur3-wrist`, 7 `panda`.
pub fn robot_for_dof(dof: usize) -> Option<Robot> {
    let name = match dof {
        10 => "panda-wrist",
        9 => "ur3-wrist",
        7 => "panda",
        _ => return None,
    };
    Robot::builtin(name).ok()
}

/// Evaluates `model` on every demonstration of `data` (same primitive, arm and condition
/// fields). Tip errors use FK through `robot` when given and of matching dof. A task-space
/// model is compared with the demonstrations in its own frame ([`Dataset::to_task_space`]:
/// the recorded tip poses, whatever robot recorded them), its tip error from the predicted
/// positions.
///
/// # Errors
/// [`Error::Dataset`] when the condition fields or dof differ from the model's (or, for a
/// task-space model, the data has no tip poses and frames), generation and kinematics errors.
pub fn evaluate(
    model: &dyn TrajectoryModel,
    data: &Dataset,
    robot: Option<&Robot>,
) -> Result<EvalReport> {
    let m = model.manifest();
    let in_frame;
    let task = m.space == Space::Task;
    let data = match (&m.frame, task && data.space != Space::Task) {
        (Some(frame), true) => {
            in_frame = data.to_task_space(frame)?;
            &in_frame
        }
        (None, true) => {
            return Err(Error::Manifest("a task-space model without a frame".into()));
        }
        (_, false) => data,
    };
    if data.dof != m.dof {
        return Err(Error::Dataset(format!(
            "held-out data has {} joints, the model {}",
            data.dof, m.dof
        )));
    }
    let names: Vec<&str> = data.condition.iter().map(|c| c.name.as_str()).collect();
    let want: Vec<&str> = m.condition.iter().map(|c| c.name.as_str()).collect();
    if names != want {
        return Err(Error::Dataset(format!(
            "held-out condition fields {names:?} differ from the model's {want:?}"
        )));
    }
    if data.demos.is_empty() {
        return Err(Error::Dataset("no held-out demonstrations".into()));
    }
    let robot = robot.filter(|r| r.dof() == m.dof && !task);
    let mut kin = robot.map(|r| (r, r.workspace(), r.workspace()));
    let dof = m.dof;
    let mut ws = model.workspace();
    let (mut sq, mut n) = (0.0, 0usize);
    let (mut tip_sq, mut tip_n) = (0.0, 0usize);
    let (mut end_tip, mut end_joint) = (0.0, 0.0);
    let mut gen_s = 0.0;
    for demo in &data.demos {
        let mut q = vec![0.0; demo.q.len()];
        let start = Instant::now();
        model.generate_into(&demo.condition, &demo.t, &mut ws, &mut q, None)?;
        gen_s += start.elapsed().as_secs_f64();
        for (a, b) in q.iter().zip(&demo.q) {
            sq += (a - b).powi(2);
        }
        n += q.len();
        let last = demo.len() - 1;
        end_joint += crate::blend::joint_distance(&q[last * dof..], &demo.q[last * dof..]);
        if task {
            for (i, (ra, rb)) in q
                .chunks_exact(dof)
                .zip(demo.q.chunks_exact(dof))
                .enumerate()
            {
                let d2: f64 = ra[..3]
                    .iter()
                    .zip(&rb[..3])
                    .map(|(a, b)| (a - b).powi(2))
                    .sum();
                tip_sq += d2;
                tip_n += 1;
                if i == last {
                    end_tip += d2.sqrt();
                }
            }
        } else if let Some((r, wa, wb)) = kin.as_mut() {
            for (i, (ra, rb)) in q
                .chunks_exact(dof)
                .zip(demo.q.chunks_exact(dof))
                .enumerate()
            {
                let pa = r.forward(ra, wa)?.translation;
                let pb = r.forward(rb, wb)?.translation;
                let d2 = (pa - pb).norm_squared();
                tip_sq += d2;
                tip_n += 1;
                if i == last {
                    end_tip += d2.sqrt();
                }
            }
        }
    }
    let e = data.demos.len() as f64;
    // 4000 x dof generation timing.
    let t4000 = crate::uniform_times(4000);
    let mut q4000 = vec![0.0; 4000 * dof];
    let c0 = &data.demos[0].condition;
    let mut times = Vec::with_capacity(5);
    model.generate_into(c0, &t4000, &mut ws, &mut q4000, None)?;
    for _ in 0..5 {
        let start = Instant::now();
        model.generate_into(c0, &t4000, &mut ws, &mut q4000, None)?;
        times.push(start.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    Ok(EvalReport {
        primitive: m.primitive.clone(),
        arm: m.arm.clone(),
        backend: m.backend.as_str(),
        trainer: m.provenance.trainer.clone(),
        episodes: data.demos.len(),
        joint_rmse_rad: (sq / n.max(1) as f64).sqrt(),
        tip_rmse_m: (task || kin.is_some()).then(|| (tip_sq / tip_n.max(1) as f64).sqrt()),
        endpoint_tip_m: (task || kin.is_some()).then(|| end_tip / e),
        endpoint_joint_rad: end_joint / e,
        generation_ms: gen_s * 1e3 / e,
        generation_4000_ms: times[2],
    })
}
