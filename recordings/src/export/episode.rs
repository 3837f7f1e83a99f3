//! Episode rows, resampling and the column layout.

use super::{Resample, Target};
use crate::value::Value;

/// Latest value of every field of one arm (zero-order hold between messages).
#[derive(Debug, Clone)]
pub(crate) struct Latest {
    q: Vec<f64>,
    dq: Vec<f64>,
    tau: Vec<f64>,
    flange: [f64; 7],
    tip: [f64; 7],
    we: [f64; 6],
    ws: [f64; 6],
    jaw: f64,
    /// Joint names from the joint-state message (empty until a message names them).
    pub names: Vec<String>,
    scratch: Vec<f64>,
}

impl Default for Latest {
    fn default() -> Self {
        Latest {
            q: Vec::new(),
            dq: Vec::new(),
            tau: Vec::new(),
            flange: [f64::NAN; 7],
            tip: [f64::NAN; 7],
            we: [f64::NAN; 6],
            ws: [f64::NAN; 6],
            jaw: f64::NAN,
            names: Vec::new(),
            scratch: Vec::new(),
        }
    }
}

fn num(v: Option<&Value>) -> f64 {
    v.and_then(Value::as_f64).unwrap_or(f64::NAN)
}

/// Finds a pose in a message: PoseStamped, Pose, PoseWithCovariance(Stamped), TransformStamped.
fn find_pose(v: &Value) -> Option<[f64; 7]> {
    for path in ["", "pose", "pose.pose", "transform"] {
        let p = v.path(path)?;
        let (pos, rot) = match (p.field("position"), p.field("orientation")) {
            (Some(a), Some(b)) => (a, b),
            _ => match (p.field("translation"), p.field("rotation")) {
                (Some(a), Some(b)) => (a, b),
                _ => continue,
            },
        };
        return Some([
            num(pos.field("x")),
            num(pos.field("y")),
            num(pos.field("z")),
            num(rot.field("x")),
            num(rot.field("y")),
            num(rot.field("z")),
            num(rot.field("w")),
        ]);
    }
    None
}

fn find_wrench(v: &Value) -> Option<[f64; 6]> {
    for path in ["", "wrench", "wrench.wrench"] {
        let w = v.path(path)?;
        if let (Some(f), Some(t)) = (w.field("force"), w.field("torque")) {
            return Some([
                num(f.field("x")),
                num(f.field("y")),
                num(f.field("z")),
                num(t.field("x")),
                num(t.field("y")),
                num(t.field("z")),
            ]);
        }
    }
    // A plain array of six numbers also works.
    let mut out = Vec::new();
    if v.flatten_f64(&mut out) && out.len() == 6 {
        return Some([out[0], out[1], out[2], out[3], out[4], out[5]]);
    }
    None
}

impl Latest {
    /// Updates one field from a message value; false if the value has the wrong shape.
    pub fn set(&mut self, target: Target, v: &Value) -> bool {
        self.set_inner(target, v)
    }

    /// Takes the joint names from a `name` array beside the joint positions, once.
    pub fn set_names(&mut self, v: &Value) {
        if !self.names.is_empty() {
            return;
        }
        if let Value::Array(items) = v {
            let names: Option<Vec<String>> = items
                .iter()
                .map(|x| x.as_str().map(str::to_owned))
                .collect();
            if let Some(names) = names
                && names.len() == self.q.len()
                && names.iter().all(|n| !n.is_empty())
            {
                self.names = names;
            }
        }
    }

    fn set_inner(&mut self, target: Target, v: &Value) -> bool {
        match target {
            Target::Q | Target::Dq | Target::Tau => {
                self.scratch.clear();
                if !v.flatten_f64(&mut self.scratch) {
                    return false;
                }
                let dst = match target {
                    Target::Q => &mut self.q,
                    Target::Dq => &mut self.dq,
                    _ => &mut self.tau,
                };
                dst.clear();
                dst.extend_from_slice(&self.scratch);
                true
            }
            Target::Flange | Target::Tip => match find_pose(v) {
                Some(p) => {
                    if target == Target::Flange {
                        self.flange = p;
                    } else {
                        self.tip = p;
                    }
                    true
                }
                None => false,
            },
            Target::WrenchEstimated | Target::WrenchSensor => match find_wrench(v) {
                Some(w) => {
                    if target == Target::WrenchEstimated {
                        self.we = w;
                    } else {
                        self.ws = w;
                    }
                    true
                }
                None => false,
            },
            Target::Jaw => {
                self.scratch.clear();
                if !v.flatten_f64(&mut self.scratch) {
                    return false;
                }
                self.jaw = self.scratch.first().copied().unwrap_or(f64::NAN);
                true
            }
        }
    }
}

/// Rows collected for one episode: times and a row-major `T × width` matrix.
#[derive(Debug, Default)]
pub(crate) struct Rows {
    t_ns: Vec<u64>,
    data: Vec<f64>,
    n: Option<usize>,
    names: Vec<String>,
    /// Rows whose joint count differed from the first row's.
    pub mismatched: usize,
}

impl Rows {
    pub fn push(&mut self, t: u64, l: &Latest) {
        let n = *self.n.get_or_insert(l.q.len());
        if self.names.is_empty() && l.names.len() == n {
            self.names.clone_from(&l.names);
        }
        if l.q.len() != n {
            self.mismatched += 1;
            return;
        }
        let pad = |v: &[f64], out: &mut Vec<f64>| {
            for i in 0..n {
                out.push(v.get(i).copied().unwrap_or(f64::NAN));
            }
        };
        self.t_ns.push(t);
        pad(&l.q, &mut self.data);
        pad(&l.dq, &mut self.data);
        pad(&l.tau, &mut self.data);
        self.data.extend_from_slice(&l.flange);
        self.data.extend_from_slice(&l.tip);
        self.data.extend_from_slice(&l.we);
        self.data.extend_from_slice(&l.ws);
        self.data.push(l.jaw);
    }
    pub fn len(&self) -> usize {
        self.t_ns.len()
    }
    pub fn is_empty(&self) -> bool {
        self.t_ns.is_empty()
    }
    pub fn last_t(&self) -> Option<u64> {
        self.t_ns.last().copied()
    }
    /// The median spacing of the rows, s (None with fewer than two rows).
    pub fn median_dt_s(&self) -> Option<f64> {
        let mut dts: Vec<u64> = self.t_ns.windows(2).map(|w| w[1] - w[0]).collect();
        if dts.is_empty() {
            return None;
        }
        dts.sort_unstable();
        Some(dts[dts.len() / 2] as f64 * 1e-9)
    }
}

/// Column layout for `n` joints.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Layout {
    /// Joint count.
    pub n: usize,
}

impl Layout {
    /// Values per row.
    pub fn width(&self) -> usize {
        3 * self.n + 27
    }
    /// Offset of the flange pose (7 values), the tip pose, the wrenches and the jaw.
    pub fn flange(&self) -> usize {
        3 * self.n
    }
    /// Offset of the tip pose.
    pub fn tip(&self) -> usize {
        3 * self.n + 7
    }
    /// Offset of `wrench_estimated`.
    pub fn wrench_estimated(&self) -> usize {
        3 * self.n + 14
    }
    /// Offset of `wrench_sensor`.
    pub fn wrench_sensor(&self) -> usize {
        3 * self.n + 20
    }
    /// Offset of `jaw`.
    pub fn jaw(&self) -> usize {
        3 * self.n + 26
    }
    /// Names of the numeric columns, in row order.
    pub fn names(&self) -> Vec<String> {
        let mut v = Vec::with_capacity(self.width());
        for p in ["q", "dq", "tau"] {
            v.extend((0..self.n).map(|i| format!("{p}_{i}")));
        }
        for p in ["flange", "tip"] {
            v.extend(
                ["x", "y", "z", "qx", "qy", "qz", "qw"]
                    .iter()
                    .map(|s| format!("{p}_{s}")),
            );
        }
        for p in ["wrench_estimated", "wrench_sensor"] {
            v.extend((0..6).map(|i| format!("{p}_{i}")));
        }
        v.push("jaw".into());
        v
    }
}

/// A finished episode, ready for a sink.
#[derive(Debug, Clone)]
pub struct Episode {
    /// Global episode index.
    pub index: u64,
    /// Primitive.
    pub primitive: String,
    /// Arm.
    pub arm: String,
    /// Stitch index (-1 when unknown).
    pub stitch: i64,
    /// Numeric condition fields (`cond_<name>`), in the start event's order.
    pub condition: Vec<(String, f64)>,
    /// Start, ns since the epoch.
    pub start_ns: u64,
    /// Seconds from the episode start.
    pub timestamp: Vec<f64>,
    /// Normalised time in [0, 1].
    pub t_norm: Vec<f64>,
    /// Row-major `len × layout.width()`.
    pub data: Vec<f64>,
    /// Layout.
    pub layout: Layout,
    /// Joint names as recorded (empty when the source did not name its joints).
    pub joint_names: Vec<String>,
}

impl Episode {
    /// Frames.
    pub fn len(&self) -> usize {
        self.timestamp.len()
    }

    /// Whether it has no frames.
    pub fn is_empty(&self) -> bool {
        self.timestamp.is_empty()
    }

    /// One row.
    pub fn row(&self, i: usize) -> &[f64] {
        let w = self.layout.width();
        &self.data[i * w..(i + 1) * w]
    }

    #[allow(clippy::too_many_arguments)]
    pub(crate) fn build(
        index: u64,
        primitive: String,
        arm: String,
        stitch: i64,
        condition_json: &str,
        start_ns: u64,
        rows: Rows,
        resample: Resample,
    ) -> crate::Result<Episode> {
        let layout = Layout {
            n: rows.n.unwrap_or(0),
        };
        let w = layout.width();
        let t0 = rows.t_ns.first().copied().unwrap_or(start_ns);
        let src_t: Vec<f64> = rows
            .t_ns
            .iter()
            .map(|&t| t.saturating_sub(t0) as f64 * 1e-9)
            .collect();
        let duration = src_t.last().copied().unwrap_or(0.0);
        let (timestamp, data) = match resample {
            Resample::None => (src_t, rows.data),
            Resample::Rate { hz } => {
                if !(hz > 0.0 && hz.is_finite()) {
                    return Err(crate::Error::BadArgument {
                        what: "--rate",
                        value: hz.to_string(),
                        reason: "must be positive".to_owned(),
                    });
                }
                // A last frame within SNAP_S of the grid is on it.
                let count = ((duration + SNAP_S) * hz).floor() as usize + 1;
                let ts: Vec<f64> = (0..count).map(|i| i as f64 / hz).collect();
                let d = interpolate(&src_t, &rows.data, w, &ts, &layout);
                (ts, d)
            }
            Resample::Length { n } => {
                if n < 2 {
                    return Err(crate::Error::BadArgument {
                        what: "--length",
                        value: n.to_string(),
                        reason: "must be at least 2".to_owned(),
                    });
                }
                let ts: Vec<f64> = (0..n)
                    .map(|i| duration * i as f64 / (n - 1) as f64)
                    .collect();
                let d = interpolate(&src_t, &rows.data, w, &ts, &layout);
                (ts, d)
            }
        };
        let t_norm = match resample {
            Resample::Length { n } => (0..n).map(|i| i as f64 / (n - 1) as f64).collect(),
            _ if duration > 0.0 => timestamp.iter().map(|t| t / duration).collect(),
            _ => vec![0.0; timestamp.len()],
        };
        Ok(Episode {
            index,
            primitive,
            arm,
            stitch,
            condition: condition_fields(condition_json),
            start_ns: t0,
            timestamp,
            t_norm,
            data,
            layout,
            joint_names: rows.names,
        })
    }
}

/// Flattens a condition JSON object: numbers and booleans become fields, arrays of numbers
/// become `<name>_<i>`, nested objects `<name>_<key>`; strings are left out.
pub(crate) fn condition_fields(json: &str) -> Vec<(String, f64)> {
    fn walk(prefix: &str, v: &serde_json::Value, out: &mut Vec<(String, f64)>) {
        match v {
            serde_json::Value::Number(n) => {
                out.push((prefix.to_string(), n.as_f64().unwrap_or(f64::NAN)))
            }
            serde_json::Value::Bool(b) => {
                out.push((prefix.to_string(), if *b { 1.0 } else { 0.0 }))
            }
            serde_json::Value::Array(items) => {
                for (i, x) in items.iter().enumerate() {
                    walk(&format!("{prefix}_{i}"), x, out);
                }
            }
            serde_json::Value::Object(map) => {
                for (k, x) in map {
                    let name = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}_{k}")
                    };
                    walk(&name, x, out);
                }
            }
            _ => {}
        }
    }
    let mut out = Vec::new();
    if let Ok(v @ serde_json::Value::Object(_)) = serde_json::from_str::<serde_json::Value>(json) {
        walk("", &v, &mut out);
    }
    out
}

/// A sample within this much of a recorded frame takes that frame as is: timestamps carry
/// nanosecond rounding (a 100 Hz clock in floating point steps 9 999 999 or 10 000 001 ns now
/// and then), so resampling frames that are on the grid (an imported LeRobot dataset, the
/// recorder's own 100 Hz at `--rate 100`) changes no value. 1 us is 1e-4 of a 100 Hz period.
const SNAP_S: f64 = 1e-6;

/// Linear interpolation of every column at times `ts`; quaternions are sign-aligned and
/// renormalised. Times outside the source range clamp to the ends.
fn interpolate(src_t: &[f64], src: &[f64], w: usize, ts: &[f64], layout: &Layout) -> Vec<f64> {
    let mut out = Vec::with_capacity(ts.len() * w);
    if src_t.is_empty() {
        return out;
    }
    let mut k = 0usize;
    for &t in ts {
        while k + 1 < src_t.len() && src_t[k + 1] <= t {
            k += 1;
        }
        let a = &src[k * w..(k + 1) * w];
        if k + 1 >= src_t.len() || t <= src_t[k] + SNAP_S {
            out.extend_from_slice(a);
            continue;
        }
        let b = &src[(k + 1) * w..(k + 2) * w];
        if t >= src_t[k + 1] - SNAP_S {
            out.extend_from_slice(b);
            continue;
        }
        let span = src_t[k + 1] - src_t[k];
        let s = if span > 0.0 {
            (t - src_t[k]) / span
        } else {
            0.0
        };
        let base = out.len();
        for i in 0..w {
            out.push(a[i] + (b[i] - a[i]) * s);
        }
        for q0 in [layout.flange() + 3, layout.tip() + 3] {
            let qa = &a[q0..q0 + 4];
            let qb = &b[q0..q0 + 4];
            let dot: f64 = qa.iter().zip(qb).map(|(x, y)| x * y).sum();
            let sign = if dot < 0.0 { -1.0 } else { 1.0 };
            let mut q = [0.0; 4];
            for j in 0..4 {
                q[j] = qa[j] + (sign * qb[j] - qa[j]) * s;
            }
            let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm > 0.0 {
                for j in 0..4 {
                    out[base + q0 + j] = q[j] / norm;
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolation_is_linear_and_quaternions_unit() {
        let layout = Layout { n: 1 };
        let w = layout.width();
        let mut src = vec![0.0; 2 * w];
        src[0] = 0.0;
        src[w] = 2.0;
        // Flange quaternion from identity to 90 degrees about z.
        src[layout.flange() + 6] = 1.0;
        src[w + layout.flange() + 5] = std::f64::consts::FRAC_1_SQRT_2;
        src[w + layout.flange() + 6] = std::f64::consts::FRAC_1_SQRT_2;
        let out = interpolate(&[0.0, 1.0], &src, w, &[0.0, 0.25, 1.0, 2.0], &layout);
        assert_eq!(out.len(), 4 * w);
        assert!((out[w] - 0.5).abs() < 1e-12);
        let q = &out[w + layout.flange() + 3..w + layout.flange() + 7];
        assert!((q.iter().map(|x| x * x).sum::<f64>() - 1.0).abs() < 1e-12);
        assert_eq!(out[3 * w], 2.0, "clamped at the end");
    }

    #[test]
    fn condition_flattening() {
        let c = condition_fields(r#"{"depth":0.004,"target":[1,2],"name":"x","o":{"k":true}}"#);
        let names: Vec<&str> = c.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["depth", "o_k", "target_0", "target_1"]);
    }

    #[test]
    fn layout_names() {
        let l = Layout { n: 2 };
        let names = l.names();
        assert_eq!(names.len(), l.width());
        assert_eq!(names[l.flange()], "flange_x");
        assert_eq!(names[l.tip() + 6], "tip_qw");
        assert_eq!(names[l.jaw()], "jaw");
    }
}
