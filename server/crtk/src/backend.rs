//! [`CrtkArms`]: the two CRTK arms as a [`RobotBackend`] (the loop's side; no allocation, no
//! blocking) and [`CrtkHandle`] (the server's side: enable, home, disable with a timeout,
//! status).

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::sync::mpsc::Sender;
use std::time::{Duration, Instant};

use nalgebra::Isometry3;
use suture_control::{ARMS, ArmState, BackendError, MAX_DOF, PoseXyzw, RobotBackend};
use suture_kinematics::{Robot, Workspace};

use crate::exchange::{Exchange, Measured, OpState};
use crate::{Error, StateCommand};

/// The sentences a fault of one arm is reported with, built once at start (the loop carries
/// them as `&'static str`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Sentences {
    pub silent: &'static str,
    pub outside_limits: &'static str,
    pub disabled: &'static str,
    pub never_heard: &'static str,
}

impl Sentences {
    pub(crate) fn new(role: &str, ns: &str, watchdog: Duration, tolerance_rad: f64) -> Self {
        let leak = |s: String| -> &'static str { Box::leak(s.into_boxed_str()) };
        Self {
            silent: leak(format!(
                "{role} arm {ns}: no measured_js for more than {} ms (the watchdog)",
                watchdog.as_millis()
            )),
            outside_limits: leak(format!(
                "{role} arm {ns}: measured_js reports joints more than {tolerance_rad} rad \
                 ({} mm for a prismatic joint) outside the robot model's limits",
                tolerance_rad * suture_kinematics::PRISMATIC_M_PER_RAD * 1e3
            )),
            disabled: leak(format!(
                "{role} arm {ns} is not ENABLED while a motion runs"
            )),
            never_heard: leak(format!("{role} arm {ns}: no measured_js yet")),
        }
    }
}

/// The two arms of a CRTK cell as the control loop drives them: `set_target` + `write` hand
/// the targets to the node thread (which publishes `servo_jp` at the CRTK rate while they
/// advance), `read` takes the newest measurement and checks it (FAULT, the watchdog, the
/// joint limits). No scene: success checks are the joint-settle checks.
#[derive(Debug)]
pub struct CrtkArms {
    robot: Arc<Robot>,
    exchange: Arc<Exchange>,
    world_from_base: [Isometry3<f64>; ARMS],
    ws: [Workspace; ARMS],
    state: [ArmState; ARMS],
    snap: [Measured; ARMS],
    target: [[f64; MAX_DOF]; ARMS],
    jaw_target: [f64; ARMS],
    /// Per arm, a target set since the last write that reached the node thread.
    pending: [bool; ARMS],
    seq: [u64; ARMS],
    /// A target was set since the last read (the arms are being driven).
    driven: bool,
    braked: bool,
    watchdog: Duration,
    /// How far past a joint limit a measurement may lie before it faults (rad).
    limit_tolerance_rad: f64,
    sentences: [Sentences; ARMS],
}

impl CrtkArms {
    pub(crate) fn new(
        robot: Arc<Robot>,
        exchange: Arc<Exchange>,
        world_from_base: [Isometry3<f64>; ARMS],
        (watchdog, limit_tolerance_rad): (Duration, f64),
        sentences: [Sentences; ARMS],
    ) -> Result<Self, Error> {
        let n = robot.dof();
        if n > MAX_DOF {
            return Err(Error::TooManyJoints { dof: n });
        }
        let snap = [exchange.measured(0), exchange.measured(1)];
        let state = [
            ArmState::new(n, &snap[0].q[..n]),
            ArmState::new(n, &snap[1].q[..n]),
        ];
        let mut arms = Self {
            ws: [robot.workspace(), robot.workspace()],
            robot,
            exchange,
            world_from_base,
            state,
            snap,
            target: [snap[0].q, snap[1].q],
            jaw_target: [snap[0].jaw.unwrap_or(0.0), snap[1].jaw.unwrap_or(0.0)],
            pending: [false; ARMS],
            seq: [0; ARMS],
            driven: false,
            braked: false,
            watchdog,
            limit_tolerance_rad,
            sentences,
        };
        arms.refresh();
        Ok(arms)
    }

    /// Copies the snapshots into the arm states (joints, jaw, poses by FK).
    fn refresh(&mut self) {
        let n = self.robot.dof();
        let wrist = self.robot.wrist_start();
        for a in 0..ARMS {
            let m = &self.snap[a];
            let s = &mut self.state[a];
            s.q[..n].copy_from_slice(&m.q[..n]);
            s.dq[..n].copy_from_slice(&m.dq[..n]);
            s.tau[..n].copy_from_slice(&m.effort[..n]);
            s.q_filtered = self.target[a];
            s.jaw = m.jaw.unwrap_or(self.jaw_target[a]);
            if let Ok(base_from_tip) = self.robot.forward(&m.q[..n], &mut self.ws[a]) {
                let base_from_tip = *base_from_tip;
                let world_from_tip =
                    self.world_from_base[a] * suture_planner::to_isometry(&base_from_tip);
                s.tip = PoseXyzw::from_isometry(&world_from_tip);
                let flange = match wrist {
                    Some(w) if w > 0 => self.ws[a].joint_frames()[w - 1],
                    _ => base_from_tip,
                };
                s.flange = PoseXyzw::from_isometry(
                    &(self.world_from_base[a] * suture_planner::to_isometry(&flange)),
                );
            }
        }
    }

    /// The first fault of arm `a` in its snapshot, if any.
    fn check(&self, a: usize, now: Instant) -> Result<(), BackendError> {
        let m = &self.snap[a];
        if let Some(what) = m.fault {
            return Err(BackendError::Fault { what });
        }
        let Some(at) = m.last_at else {
            return Err(BackendError::Timeout {
                what: self.sentences[a].never_heard,
                waited_ms: u64::try_from(self.watchdog.as_millis()).unwrap_or(u64::MAX),
            });
        };
        let silent = now.saturating_duration_since(at);
        if silent > self.watchdog {
            return Err(BackendError::Timeout {
                what: self.sentences[a].silent,
                waited_ms: u64::try_from(silent.as_millis()).unwrap_or(u64::MAX),
            });
        }
        // A measurement, not a command: a real arm tracking a target on its limit may overshoot
        // it by its tracking error. Targets are checked against the limits themselves.
        // A prismatic joint's tolerance is in radian-equivalents (1 mm of a PSM's insertion).
        let tol = self.limit_tolerance_rad;
        let outside = m.q[..m.n]
            .iter()
            .zip(self.robot.limits())
            .zip(self.robot.joint_kinds())
            .any(|((&q, l), k)| {
                let tol = tol * k.per_rad();
                !q.is_finite() || q < l.lower - tol || q > l.upper + tol
            });
        if m.n != self.robot.dof() || outside {
            return Err(BackendError::Fault {
                what: self.sentences[a].outside_limits,
            });
        }
        // Paused by the server (the task is paused, the loop holds the motion): PAUSED is the
        // state asked for. Paused on their own, or in any other state, the arms cannot follow.
        let paused_here = m.op == OpState::Paused && self.exchange.paused.load(Ordering::Acquire);
        if self.driven && m.op != OpState::Enabled && !paused_here {
            return Err(BackendError::Fault {
                what: self.sentences[a].disabled,
            });
        }
        Ok(())
    }
}

impl RobotBackend for CrtkArms {
    fn name(&self) -> &'static str {
        "crtk"
    }

    fn robot(&self) -> &Arc<Robot> {
        &self.robot
    }

    fn state(&self, arm: usize) -> &ArmState {
        &self.state[arm.min(ARMS - 1)]
    }

    fn set_target(&mut self, arm: usize, q: &[f64], jaw: f64) -> Result<(), BackendError> {
        if arm >= ARMS {
            return Err(BackendError::NoSuchArm(arm));
        }
        let n = self.robot.dof();
        self.robot.check_limits(q)?;
        if !jaw.is_finite() {
            return Err(BackendError::Kinematics(
                suture_kinematics::Error::NotFinite {
                    what: "jaw",
                    index: 0,
                },
            ));
        }
        self.target[arm][..n].copy_from_slice(&q[..n]);
        self.jaw_target[arm] = jaw;
        self.pending[arm] = true;
        self.driven = true;
        Ok(())
    }

    fn hold(&mut self, arm: usize) {
        if arm >= ARMS {
            return;
        }
        // The arm's own position: one more servo_jp there, then nothing (a CRTK arm holds its
        // last setpoint).
        self.target[arm] = self.state[arm].q;
        self.jaw_target[arm] = self.state[arm].jaw;
        self.pending[arm] = !self.braked;
    }

    fn set_brakes(&mut self, on: bool) {
        self.braked = on;
        if on {
            self.pending = [false; ARMS];
        }
        // The node thread sends `disable` to both arms on the rising edge.
        self.exchange.braked.store(on, Ordering::Release);
    }

    fn brakes(&self) -> bool {
        self.braked
    }

    fn write(&mut self, _dt_s: f64) -> Result<(), BackendError> {
        if !self.exchange.is_alive() {
            return Err(BackendError::Disconnected {
                what: "the CRTK node thread",
            });
        }
        if self.braked || !self.pending.iter().any(|p| *p) {
            return Ok(());
        }
        // A busy lock (the node thread is copying) retries at the next period.
        if let Ok(mut t) = self.exchange.targets.try_lock() {
            for a in 0..ARMS {
                if self.pending[a] {
                    self.seq[a] += 1;
                    t.q[a] = self.target[a];
                    t.jaw[a] = self.jaw_target[a];
                    t.seq[a] = self.seq[a];
                    self.pending[a] = false;
                }
            }
        }
        Ok(())
    }

    fn read(&mut self) -> Result<(), BackendError> {
        if !self.exchange.is_alive() {
            return Err(BackendError::Disconnected {
                what: "the CRTK node thread",
            });
        }
        for a in 0..ARMS {
            // A busy lock keeps last tick's snapshot (the watchdog still sees its age).
            if let Ok(m) = self.exchange.measured[a].try_lock() {
                self.snap[a] = *m;
            }
        }
        self.refresh();
        let now = Instant::now();
        let out = self.check(0, now).and_then(|()| self.check(1, now));
        self.driven = false;
        out
    }
}

/// Per arm, what `GET /api/v1/robot` shows of a CRTK arm.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ArmStatus {
    /// The CRTK namespace (`/PSM1`).
    pub namespace: String,
    /// The operating state.
    pub state: OpState,
    /// `is_homed`.
    pub is_homed: bool,
    /// `is_busy`.
    pub is_busy: bool,
    /// `measured_js` messages received.
    pub measured_js_received: u64,
    /// Age of the newest `measured_js` (ms), when one arrived.
    pub measured_js_age_ms: Option<f64>,
    /// The fault being reported, if any.
    pub fault: Option<String>,
}

/// Timing of the `servo_jp` stream (since start).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ServoStats {
    /// `servo_jp` messages published (both arms).
    pub published: u64,
    /// Publish cycles that carried a target.
    pub cycles: usize,
    /// Cycles per second while the stream ran without gaps over 50 ms (Hz).
    pub rate_hz: f64,
    /// Age of the newest measurement at each publish (publish time minus the newest
    /// `measured_js` stamp), median and 99th percentile (ms).
    pub age_p50_ms: f64,
    /// See `age_p50_ms`.
    pub age_p99_ms: f64,
}

/// The server's handle on the CRTK arms: state commands that wait for the matching operating
/// state, and status. Blocking: call it from a blocking worker, never from the loop.
#[derive(Debug, Clone)]
pub struct CrtkHandle {
    pub(crate) exchange: Arc<Exchange>,
    pub(crate) commands: Sender<(usize, StateCommand)>,
    pub(crate) namespaces: [String; ARMS],
    pub(crate) roles: [&'static str; ARMS],
}

impl CrtkHandle {
    /// Sends `command` to arm `arm` without waiting.
    ///
    /// # Errors
    /// [`Error::NodeGone`] when the node thread has ended.
    pub fn send(&self, arm: usize, command: StateCommand) -> Result<(), Error> {
        self.commands
            .send((arm.min(ARMS - 1), command))
            .map_err(|_| Error::NodeGone)
    }

    fn wait(
        &self,
        arm: usize,
        what: &'static str,
        timeout: Duration,
        done: impl Fn(&Measured) -> bool,
    ) -> Result<(), Error> {
        let until = Instant::now() + timeout;
        loop {
            let m = self.exchange.measured(arm);
            if done(&m) {
                return Ok(());
            }
            if !self.exchange.is_alive() {
                return Err(Error::NodeGone);
            }
            if Instant::now() >= until {
                return Err(Error::StateTimeout {
                    arm: self.roles[arm],
                    namespace: self.namespaces[arm].clone(),
                    awaited: what,
                    state: m.op,
                    is_homed: m.homed,
                    timeout_ms: u64::try_from(timeout.as_millis()).unwrap_or(u64::MAX),
                    fault: m.fault.map(str::to_owned),
                });
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Enables each arm that is not ENABLED (waiting for ENABLED), then homes each that is not
    /// homed (waiting for `is_homed` and not `is_busy`): what `POST /task/enable` and Go need.
    ///
    /// # Errors
    /// [`Error::StateTimeout`] naming the arm and the state it stayed in; [`Error::NodeGone`].
    pub fn enable_and_home(
        &self,
        enable_timeout: Duration,
        home_timeout: Duration,
    ) -> Result<(), Error> {
        for a in 0..ARMS {
            match self.exchange.measured(a).op {
                OpState::Enabled => {}
                // Left paused by a paused task that was aborted: CRTK resumes a PAUSED arm.
                OpState::Paused => self.send(a, StateCommand::Resume)?,
                _ => self.send(a, StateCommand::Enable)?,
            }
        }
        for a in 0..ARMS {
            self.wait(a, "ENABLED", enable_timeout, |m| m.op == OpState::Enabled)?;
        }
        self.exchange.paused.store(false, Ordering::Release);
        for a in 0..ARMS {
            if !self.exchange.measured(a).homed {
                self.send(a, StateCommand::Home)?;
            }
        }
        for a in 0..ARMS {
            self.wait(a, "homed", home_timeout, |m| {
                m.op == OpState::Enabled && m.homed && !m.busy
            })?;
        }
        Ok(())
    }

    /// Pauses both arms (`pause`, waiting for PAUSED) while the task is paused: they stop
    /// following servo commands, which are not sent until [`CrtkHandle::resume`]. An arm that
    /// is not ENABLED is left as it is (a paused task on disabled arms has nothing to pause).
    ///
    /// # Errors
    /// [`Error::StateTimeout`]; [`Error::NodeGone`].
    pub fn pause(&self, timeout: Duration) -> Result<(), Error> {
        self.exchange.paused.store(true, Ordering::Release);
        let enabled: [bool; ARMS] =
            std::array::from_fn(|a| self.exchange.measured(a).op == OpState::Enabled);
        for a in (0..ARMS).filter(|&a| enabled[a]) {
            self.send(a, StateCommand::Pause)?;
        }
        for a in (0..ARMS).filter(|&a| enabled[a]) {
            self.wait(a, "PAUSED", timeout, |m| m.op == OpState::Paused)?;
        }
        Ok(())
    }

    /// Resumes paused arms (`resume`, waiting for ENABLED); servo commands flow again once
    /// both are ENABLED, from the target the loop held.
    ///
    /// # Errors
    /// [`Error::StateTimeout`] (the arms stay marked paused, so nothing is sent to them);
    /// [`Error::NodeGone`].
    pub fn resume(&self, timeout: Duration) -> Result<(), Error> {
        for a in 0..ARMS {
            if self.exchange.measured(a).op == OpState::Paused {
                self.send(a, StateCommand::Resume)?;
            }
        }
        for a in 0..ARMS {
            self.wait(a, "ENABLED", timeout, |m| m.op != OpState::Paused)?;
        }
        self.exchange.paused.store(false, Ordering::Release);
        Ok(())
    }

    /// Whether the server has the arms paused.
    pub fn paused(&self) -> bool {
        self.exchange.paused.load(Ordering::Acquire)
    }

    /// Sends `disable` to both arms and waits for DISABLED.
    ///
    /// # Errors
    /// [`Error::StateTimeout`]; [`Error::NodeGone`].
    pub fn disable(&self, timeout: Duration) -> Result<(), Error> {
        for a in 0..ARMS {
            self.send(a, StateCommand::Disable)?;
        }
        for a in 0..ARMS {
            self.wait(a, "DISABLED", timeout, |m| {
                matches!(m.op, OpState::Disabled | OpState::Fault)
            })?;
        }
        // Disabled arms are not paused; enabling them starts afresh.
        self.exchange.paused.store(false, Ordering::Release);
        Ok(())
    }

    /// Both arms now.
    pub fn status(&self) -> [ArmStatus; ARMS] {
        let now = Instant::now();
        std::array::from_fn(|a| {
            let m = self.exchange.measured(a);
            ArmStatus {
                namespace: self.namespaces[a].clone(),
                state: m.op,
                is_homed: m.homed,
                is_busy: m.busy,
                measured_js_received: m.received,
                measured_js_age_ms: m
                    .last_at
                    .map(|t| now.saturating_duration_since(t).as_secs_f64() * 1e3),
                fault: m.fault.map(str::to_owned),
            }
        })
    }

    /// The `servo_jp` stream's timing so far.
    pub fn servo_stats(&self) -> ServoStats {
        let s = Exchange::lock(&self.exchange.samples);
        let mut age = s.age_us.clone();
        age.sort_by(f64::total_cmp);
        let pct = |v: &[f64], p: f64| -> f64 {
            if v.is_empty() {
                return f64::NAN;
            }
            let i = ((v.len() - 1) as f64 * p).round() as usize;
            v[i.min(v.len() - 1)] / 1e3
        };
        // The rate over the stretches where the stream ran (gaps over 50 ms: idle, between
        // motions).
        let (mut span_us, mut gaps) = (0.0, 0usize);
        for w in s.publish_us.windows(2) {
            let d = w[1] - w[0];
            if d <= 50_000.0 {
                span_us += d;
            } else {
                gaps += 1;
            }
        }
        let intervals = s.publish_us.len().saturating_sub(1 + gaps);
        ServoStats {
            published: self.exchange.servo_published.load(Ordering::Relaxed),
            cycles: s.publish_us.len(),
            rate_hz: if span_us > 0.0 {
                intervals as f64 / (span_us / 1e6)
            } else {
                f64::NAN
            },
            age_p50_ms: pct(&age, 0.5),
            age_p99_ms: pct(&age, 0.99),
        }
    }

    /// Ends the node thread (the loop's next read reports the link lost).
    pub fn shutdown(&self) {
        self.exchange.shutdown.store(true, Ordering::Release);
    }
}

#[cfg(test)]
mod tests {
    use suture_counting_alloc::{Counting, allocations};

    use super::*;

    #[global_allocator]
    static GLOBAL: Counting = Counting;

    /// The measured-limit tolerance of these tests (rad).
    const TOLERANCE: f64 = 0.01;

    /// Arms at home, ENABLED and just heard, behind a fresh exchange (no DDS).
    fn arms() -> (CrtkArms, Arc<Exchange>) {
        let robot = Arc::new(Robot::builtin("panda-wrist").unwrap());
        let ex = Arc::new(Exchange::new());
        let n = robot.dof();
        for a in 0..ARMS {
            let mut m = Exchange::lock(&ex.measured[a]);
            m.n = n;
            m.q[..n].copy_from_slice(robot.home());
            m.op = OpState::Enabled;
            m.homed = true;
            m.received = 1;
            m.last_at = Some(Instant::now());
        }
        let s = Sentences::new("primary", "/PSM1", Duration::from_millis(50), TOLERANCE);
        let arms = CrtkArms::new(
            robot,
            ex.clone(),
            [Isometry3::identity(); ARMS],
            (Duration::from_millis(50), TOLERANCE),
            [s, s],
        )
        .unwrap();
        (arms, ex)
    }

    #[test]
    fn the_loops_side_allocates_nothing_and_hands_every_target_over() {
        let (mut arms, ex) = arms();
        let home = arms.robot.home().to_vec();
        let mut q = home.clone();
        let before = allocations();
        for k in 0..200 {
            q[0] = home[0] + 1e-4 * k as f64;
            for a in 0..ARMS {
                arms.set_target(a, &q, 0.1).unwrap();
            }
            arms.write(1e-3).unwrap();
            for a in 0..ARMS {
                Exchange::lock(&ex.measured[a]).last_at = Some(Instant::now());
            }
            arms.read().unwrap();
        }
        assert_eq!(allocations() - before, 0);
        let t = *Exchange::lock(&ex.targets);
        assert_eq!(t.seq, [200, 200]);
        assert_eq!(t.q[1][0], q[0]);
        assert_eq!(t.jaw, [0.1, 0.1]);
        // The tip pose comes from FK of the measured joints.
        assert!(arms.state(0).tip.position_m.iter().any(|v| *v != 0.0));
        // Out-of-limit targets are refused before they reach the exchange.
        let mut bad = home.clone();
        bad[3] = 10.0;
        assert!(arms.set_target(0, &bad, 0.0).is_err());
        assert_eq!(Exchange::lock(&ex.targets).seq, [200, 200]);
    }

    #[test]
    fn a_read_faults_on_fault_silence_limits_and_a_disabled_or_self_paused_arm_under_motion() {
        let (mut arms, ex) = arms();
        assert!(arms.read().is_ok());
        Exchange::lock(&ex.measured[1]).fault = Some("secondary arm /PSM2 reported FAULT: x");
        assert_eq!(
            arms.read(),
            Err(BackendError::Fault {
                what: "secondary arm /PSM2 reported FAULT: x"
            })
        );
        Exchange::lock(&ex.measured[1]).fault = None;
        Exchange::lock(&ex.measured[0]).last_at =
            Instant::now().checked_sub(Duration::from_millis(80));
        assert!(
            matches!(arms.read(), Err(BackendError::Timeout { waited_ms, .. }) if waited_ms >= 80)
        );
        Exchange::lock(&ex.measured[0]).last_at = Some(Instant::now());
        Exchange::lock(&ex.measured[0]).q[3] = 10.0;
        assert!(
            matches!(arms.read(), Err(BackendError::Fault { what }) if what.contains("outside"))
        );
        // Past a limit by less than the tolerance is a tracking error; by more, a fault; NaN
        // always.
        let upper = arms.robot.limits()[3].upper;
        Exchange::lock(&ex.measured[0]).q[3] = upper + 0.5 * TOLERANCE;
        assert!(arms.read().is_ok());
        Exchange::lock(&ex.measured[0]).q[3] = upper + 1.5 * TOLERANCE;
        assert!(
            matches!(arms.read(), Err(BackendError::Fault { what }) if what.contains("0.01 rad"))
        );
        Exchange::lock(&ex.measured[0]).q[3] = f64::NAN;
        assert!(matches!(arms.read(), Err(BackendError::Fault { .. })));
        // Targets get no tolerance: a target past the limit by half of it is refused.
        let mut past = arms.robot.home().to_vec();
        past[3] = upper + 0.5 * TOLERANCE;
        assert!(arms.set_target(0, &past, 0.0).is_err());
        let home = arms.robot.home().to_vec();
        Exchange::lock(&ex.measured[0]).q[3] = home[3];
        assert!(arms.read().is_ok());
        // Disabled: fine while nothing drives the arm, a fault while something does.
        Exchange::lock(&ex.measured[0]).op = OpState::Disabled;
        assert!(arms.read().is_ok());
        arms.set_target(0, &home, 0.0).unwrap();
        assert!(
            matches!(arms.read(), Err(BackendError::Fault { what }) if what.contains("not ENABLED"))
        );
        // PAUSED under a motion: a fault when the arm paused on its own, the asked-for state
        // while the server has the arms paused (the task is paused, the loop holds).
        Exchange::lock(&ex.measured[0]).op = OpState::Paused;
        arms.set_target(0, &home, 0.0).unwrap();
        assert!(
            matches!(arms.read(), Err(BackendError::Fault { what }) if what.contains("not ENABLED"))
        );
        ex.paused.store(true, Ordering::Release);
        arms.set_target(0, &home, 0.0).unwrap();
        assert!(arms.read().is_ok());
        ex.paused.store(false, Ordering::Release);
        Exchange::lock(&ex.measured[0]).op = OpState::Enabled;
        // The brakes: nothing more is handed over.
        arms.set_brakes(true);
        let seq = Exchange::lock(&ex.targets).seq;
        arms.hold(0);
        arms.write(1e-3).unwrap();
        assert_eq!(Exchange::lock(&ex.targets).seq, seq);
        assert!(ex.braked.load(Ordering::Acquire));
    }
}
