//! The simulated cell's world: the semicircular needle, the tissue pad, the thread and the
//! "imaging" of the needle tip.
//!
//! - **Needle**: the plan's semicircle ([`suture_planner::Needle`]; needle frame: centre at the
//!   origin, wire `r (cos phi, sin phi, 0)` for body angles `phi` in `[0, pi]`, tail at 0, tip
//!   at pi). It starts on its stand (`needle.stand`) and stays where it is unless a jaw holds it.
//! - **Grasping**: a jaw *closes* when its opening falls to [`WorldParams::jaw_closed_rad`] and
//!   *opens* when it rises past [`WorldParams::jaw_released_rad`] (hysteresis). On closing, the
//!   jaw's control point (the tool tip) is projected onto the wire; the needle attaches when the
//!   point lies within [`WorldParams::grasp_tolerance_m`] of the wire and the jaw's y axis (the
//!   direction the wire lies across the jaws, [`suture_planner::Grasp`]) within
//!   [`WorldParams::grasp_tolerance_rad`] of the wire tangent. A jaw closing anywhere else grasps
//!   nothing (or the thread's free end, see below).
//! - **Rigid carry**: the attachment keeps the relative pose it had at the moment of closing,
//!   `world_from_needle = world_from_tip * tip_from_needle` (no snapping into the jaw).
//! - **Handover**: while both jaws hold the needle it follows the first holder; when that jaw
//!   opens, the other becomes the holder (its attachment is taken at that moment). A holder
//!   that opens with no other jaw on the needle drops it: it stays where it is (no gravity).
//! - **Tissue**: the plan's pad (its image rectangle on the surface `z = surface_z`). The tip
//!   (body angle pi) entering the pad from above records the entry point, leaving it the exit
//!   point, both interpolated linearly to the surface between two updates.
//! - **Thread**: a polyline of [`THREAD_POINTS`](suture_control::THREAD_POINTS) nodes, node 0 at the needle's tail, each node
//!   kept within one segment of its predecessor (follow the leader). Once the tip has entered
//!   the tissue the free end stays at the entry point (the short tail left out of the insertion
//!   point); a jaw closing within [`WorldParams::thread_grasp_tolerance_m`] of the free end holds
//!   it. Free nodes above the pad stay on or above its surface. For the knot the world counts
//!   loops: the winding of the thread's head (the needle's tail) about the vertical axis through
//!   the other jaw (the "post"), counting the head's own motion about where the post is (a post
//!   brought past a still head wraps nothing), and the pull: how far the two thread ends moved apart after the
//!   free end was grasped.
//! - **Imaging**: [`World::image_tip`] returns the true tip plus independent Gaussian noise of
//!   standard deviation [`WorldParams::imaging_noise_m`] per axis (Box-Muller on a seeded
//!   xorshift64*, so a seed gives the same sequence every run); nothing when the tip is inside
//!   the tissue (not visible).
//!
//! Nothing here allocates: every buffer is a fixed-size array, updates run inside the control
//! loop's tick.

use std::f64::consts::{PI, TAU};

use nalgebra::{Isometry3, Point3, Vector3};
use suture_planner::{Calibration, Plan, Tissue};

use suture_control::{
    ARMS, PoseXyzw, SceneLayout, THREAD_POINTS, TipImage, WorldCheck, WorldState,
};

/// Points along the wire tested for "the needle is in the tissue".
const WIRE_SAMPLES: usize = 9;

/// Parameters of the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldParams {
    /// Largest distance of a closing jaw's control point from the wire (m).
    pub grasp_tolerance_m: f64,
    /// Largest angle between the jaw's y axis and the wire tangent (rad).
    pub grasp_tolerance_rad: f64,
    /// A jaw at or below this opening is closed (rad).
    pub jaw_closed_rad: f64,
    /// A closed jaw that opens past this releases what it holds (rad).
    pub jaw_released_rad: f64,
    /// Largest distance of a closing jaw from the thread's free end to take it (m).
    pub thread_grasp_tolerance_m: f64,
    /// Thread length (m).
    pub thread_length_m: f64,
    /// Standard deviation of the imaging noise, per axis (m).
    pub imaging_noise_m: f64,
    /// Seed of the imaging noise (any value; 0 is replaced by a fixed odd constant).
    pub imaging_seed: u64,
}

impl Default for WorldParams {
    /// 3 mm / 20 degrees grasp tolerance, 0.5 mm imaging noise, a 20 cm thread.
    fn default() -> Self {
        Self {
            grasp_tolerance_m: 3e-3,
            grasp_tolerance_rad: 20f64.to_radians(),
            jaw_closed_rad: 0.05,
            jaw_released_rad: 0.15,
            thread_grasp_tolerance_m: 6e-3,
            thread_length_m: 0.2,
            imaging_noise_m: 5e-4,
            imaging_seed: 0x5eed_1e55_cafe_f00d,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Pin {
    Free,
    At(Point3<f64>),
    Jaw(usize),
}

/// The world of the simulated cell (see the module docs).
#[derive(Debug, Clone)]
pub struct World {
    params: WorldParams,
    radius_m: f64,
    stand: Isometry3<f64>,
    surface_z_m: f64,
    calibration: Calibration,
    tissue: Tissue,
    world_from_needle: Isometry3<f64>,
    tip_from_needle: [Isometry3<f64>; ARMS],
    closed: [bool; ARMS],
    prev_tip: Point3<f64>,
    pin: Pin,
    winding_prev: Option<[f64; 3]>,
    winding_rad: f64,
    pull_start_m: f64,
    rng: u64,
    state: WorldState,
}

impl World {
    /// The plan's needle on its stand, the plan's pad, a fresh thread; `jaw` the current jaw
    /// openings (a jaw already closed does not grasp until it opens and closes again).
    pub fn new(plan: &Plan, params: WorldParams, jaw: &[f64; ARMS]) -> Self {
        let scene = SceneLayout::of_plan(plan);
        let stand = scene.stand;
        let rng = if params.imaging_seed == 0 {
            0x9E37_79B9_7F4A_7C15
        } else {
            params.imaging_seed
        };
        let mut w = Self {
            params,
            radius_m: plan.needle.radius_m,
            stand,
            surface_z_m: plan.calibration.surface_z_m(),
            calibration: plan.calibration,
            tissue: plan.tissue,
            world_from_needle: stand,
            tip_from_needle: [Isometry3::identity(); ARMS],
            closed: jaw.map(|j| j <= params.jaw_closed_rad),
            prev_tip: Point3::origin(),
            pin: Pin::Free,
            winding_prev: None,
            winding_rad: 0.0,
            pull_start_m: 0.0,
            rng,
            state: WorldState {
                needle: PoseXyzw::from_isometry(&stand),
                radius_m: plan.needle.radius_m,
                tip_m: [0.0; 3],
                check: WorldCheck::default(),
                thread: [[0.0; 3]; THREAD_POINTS],
                imaged_tip_m: None,
                images: 0,
            },
        };
        w.load_needle();
        w
    }

    /// Takes a (new plan's) scene; the needle stays where it is until [`World::load_needle`].
    pub fn set_scene(&mut self, scene: &SceneLayout) {
        self.stand = scene.stand;
        self.radius_m = scene.radius_m;
        self.state.radius_m = scene.radius_m;
        self.surface_z_m = scene.calibration.surface_z_m();
        self.calibration = scene.calibration;
        self.tissue = scene.tissue;
    }

    /// Height of the tissue surface (world z, m): the calibration origin's z.
    pub fn surface_z_m(&self) -> f64 {
        self.surface_z_m
    }

    /// The state for telemetry.
    pub fn state(&self) -> &WorldState {
        &self.state
    }

    /// `world_from_needle` now.
    #[cfg(test)]
    pub fn world_from_needle(&self) -> &Isometry3<f64> {
        &self.world_from_needle
    }

    /// A needle point at body angle `phi` (world).
    pub fn wire_point(&self, phi: f64) -> Point3<f64> {
        self.world_from_needle
            * Point3::new(self.radius_m * phi.cos(), self.radius_m * phi.sin(), 0.0)
    }

    /// A fresh needle and thread on the stand (an assistant loads the next suture): nothing
    /// holds the needle, entry/exit, loops and pull are cleared. Jaws keep their state.
    pub fn load_needle(&mut self) {
        self.world_from_needle = self.stand;
        let c = &mut self.state.check;
        c.held_by = [false; ARMS];
        c.holder = None;
        c.grasp_angle_rad = [0.0; ARMS];
        c.entry_m = None;
        c.exit_m = None;
        c.thread_loops = 0.0;
        c.thread_end_held_by = None;
        c.knot_pull_m = 0.0;
        c.needles_loaded += 1;
        self.pin = Pin::Free;
        self.winding_prev = None;
        self.winding_rad = 0.0;
        self.pull_start_m = 0.0;
        // The thread lies straight from the tail, horizontally away from the pad's centre.
        let tail = self.wire_point(0.0);
        let centre = self
            .calibration
            .image_to_world([self.tissue.width_cm / 2.0, self.tissue.height_cm / 2.0]);
        let mut dir = Vector3::new(tail.x - centre.x, tail.y - centre.y, 0.0);
        let norm = dir.norm();
        dir = if norm > 1e-9 {
            dir / norm
        } else {
            -Vector3::y()
        };
        let seg = self.segment_m();
        for (i, node) in self.state.thread.iter_mut().enumerate() {
            let p = tail + dir * (seg * i as f64);
            *node = [p.x, p.y, p.z];
        }
        let tip = self.wire_point(PI);
        self.prev_tip = tip;
        let inside = self.inside(&tip);
        self.state.check.tip_in_tissue = inside;
        self.refresh();
    }

    fn segment_m(&self) -> f64 {
        self.params.thread_length_m / (THREAD_POINTS - 1) as f64
    }

    /// On the pad (its image rectangle) and below the surface.
    fn inside(&self, p: &Point3<f64>) -> bool {
        p.z < self.surface_z_m && self.on_pad(p)
    }

    fn on_pad(&self, p: &Point3<f64>) -> bool {
        let [x, y] = self.calibration.world_to_image(p);
        (0.0..=self.tissue.width_cm).contains(&x) && (0.0..=self.tissue.height_cm).contains(&y)
    }

    /// Where the segment `a -> b` crosses the surface (`b` when it does not).
    fn crossing(&self, a: &Point3<f64>, b: &Point3<f64>) -> [f64; 3] {
        let dz = a.z - b.z;
        let p = if dz.abs() > 1e-12 {
            let s = ((a.z - self.surface_z_m) / dz).clamp(0.0, 1.0);
            a + (b - a) * s
        } else {
            *b
        };
        [p.x, p.y, p.z]
    }

    /// Projects `world_from_tip`'s origin onto the wire: (distance, tangent angle, body angle).
    fn grasp_error(&self, world_from_tip: &Isometry3<f64>) -> (f64, f64, f64) {
        let needle_from_world = self.world_from_needle.inverse();
        let p = needle_from_world * Point3::from(world_from_tip.translation.vector);
        let phi = p.y.atan2(p.x).clamp(0.0, PI);
        let (s, c) = phi.sin_cos();
        let wire = Point3::new(self.radius_m * c, self.radius_m * s, 0.0);
        let dist = (p - wire).norm();
        let jaw_y = needle_from_world.rotation * (world_from_tip.rotation * Vector3::y());
        let tangent = Vector3::new(-s, c, 0.0);
        let angle = jaw_y.dot(&tangent).abs().clamp(0.0, 1.0).acos();
        (dist, angle, phi)
    }

    /// Advances the world to the arms' current tips (`world_from_tip`) and jaw openings (rad).
    /// Call once per simulated control period.
    pub fn update(&mut self, world_from_tip: &[Isometry3<f64>; ARMS], jaw: &[f64; ARMS]) {
        // Jaws opening: releases.
        for (k, &j) in jaw.iter().enumerate() {
            if self.closed[k] && j >= self.params.jaw_released_rad {
                self.closed[k] = false;
                self.release(k, world_from_tip);
            }
        }
        // Jaws closing: grasps.
        for (k, &j) in jaw.iter().enumerate() {
            if !self.closed[k] && j <= self.params.jaw_closed_rad {
                self.closed[k] = true;
                self.grasp(k, world_from_tip);
            }
        }
        // Rigid carry.
        if let Some(h) = self.state.check.holder {
            self.world_from_needle = world_from_tip[h] * self.tip_from_needle[h];
        }
        // Tissue entry and exit of the tip.
        let tip = self.wire_point(PI);
        let inside = self.inside(&tip);
        let c = &mut self.state.check;
        if inside && !c.tip_in_tissue {
            let e = self.crossing(&self.prev_tip, &tip);
            let c = &mut self.state.check;
            c.entry_m = Some(e);
            c.exit_m = None;
            c.tip_in_tissue = true;
            if self.pin == Pin::Free {
                self.pin = Pin::At(Point3::new(e[0], e[1], e[2]));
            }
        } else if !inside && c.tip_in_tissue {
            let x = self.crossing(&self.prev_tip, &tip);
            let c = &mut self.state.check;
            c.exit_m = Some(x);
            c.tip_in_tissue = false;
        }
        self.prev_tip = tip;
        self.update_thread(world_from_tip);
        self.update_knot(world_from_tip);
        self.refresh();
    }

    fn release(&mut self, k: usize, world_from_tip: &[Isometry3<f64>; ARMS]) {
        let c = &mut self.state.check;
        if c.thread_end_held_by == Some(k) {
            c.thread_end_held_by = None;
            let p = world_from_tip[k].translation.vector;
            self.pin = Pin::At(Point3::from(p));
        }
        if !c.held_by[k] {
            return;
        }
        c.held_by[k] = false;
        if c.holder == Some(k) {
            let other = 1 - k;
            if c.held_by[other] {
                // Handover: the other jaw holds the needle from now on, as it is now.
                c.holder = Some(other);
                self.tip_from_needle[other] =
                    world_from_tip[other].inverse() * self.world_from_needle;
                self.winding_prev = None;
                self.winding_rad = 0.0;
            } else {
                c.holder = None;
            }
        }
    }

    fn grasp(&mut self, k: usize, world_from_tip: &[Isometry3<f64>; ARMS]) {
        if !self.state.check.held_by[k] {
            let (dist, angle, phi) = self.grasp_error(&world_from_tip[k]);
            if dist <= self.params.grasp_tolerance_m && angle <= self.params.grasp_tolerance_rad {
                let c = &mut self.state.check;
                c.held_by[k] = true;
                c.grasp_angle_rad[k] = phi;
                self.tip_from_needle[k] = world_from_tip[k].inverse() * self.world_from_needle;
                if c.holder.is_none() {
                    c.holder = Some(k);
                    self.winding_prev = None;
                    self.winding_rad = 0.0;
                }
                return;
            }
        }
        // The thread's free end.
        let c = &self.state.check;
        if c.thread_end_held_by.is_none() && c.holder != Some(k) {
            let end = Point3::from(self.state.thread[THREAD_POINTS - 1]);
            let jaw = Point3::from(world_from_tip[k].translation.vector);
            if (end - jaw).norm() <= self.params.thread_grasp_tolerance_m {
                let head = Point3::from(self.state.thread[0]);
                self.state.check.thread_end_held_by = Some(k);
                self.pin = Pin::Jaw(k);
                self.pull_start_m = (jaw - head).norm();
                self.state.check.knot_pull_m = 0.0;
            }
        }
    }

    fn update_thread(&mut self, world_from_tip: &[Isometry3<f64>; ARMS]) {
        let seg = self.segment_m();
        let tail = self.wire_point(0.0);
        let z_min = self.surface_z_m;
        let pin = match self.pin {
            Pin::Free => None,
            Pin::At(p) => Some(p),
            Pin::Jaw(k) => Some(Point3::from(world_from_tip[k].translation.vector)),
        };
        let on_pad: [bool; THREAD_POINTS] = {
            let mut out = [false; THREAD_POINTS];
            for (o, n) in out.iter_mut().zip(&self.state.thread) {
                *o = self.on_pad(&Point3::from(*n));
            }
            out
        };
        let t = &mut self.state.thread;
        t[0] = [tail.x, tail.y, tail.z];
        let pull = |to: [f64; 3], from: [f64; 3]| -> [f64; 3] {
            let d = [from[0] - to[0], from[1] - to[1], from[2] - to[2]];
            let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            if n <= seg || n < 1e-12 {
                from
            } else {
                let s = seg / n;
                [to[0] + d[0] * s, to[1] + d[1] * s, to[2] + d[2] * s]
            }
        };
        // Follow the leader from the head ...
        for i in 1..THREAD_POINTS {
            t[i] = pull(t[i - 1], t[i]);
        }
        // ... and from the pinned end back (node 0 stays on the needle).
        if let Some(p) = pin {
            t[THREAD_POINTS - 1] = [p.x, p.y, p.z];
            for i in (1..THREAD_POINTS - 1).rev() {
                t[i] = pull(t[i + 1], t[i]);
            }
        }
        // Free nodes over the pad rest on it.
        let last = if pin.is_some() {
            THREAD_POINTS - 1
        } else {
            THREAD_POINTS
        };
        for i in 1..last {
            if on_pad[i] && t[i][2] < z_min {
                t[i][2] = z_min;
            }
        }
    }

    fn update_knot(&mut self, world_from_tip: &[Isometry3<f64>; ARMS]) {
        let c = self.state.check;
        if let Some(k) = c.thread_end_held_by {
            // Loops are counted until the free end is taken; then the pull.
            let head = Point3::from(self.state.thread[0]);
            let jaw = Point3::from(world_from_tip[k].translation.vector);
            let pull = (jaw - head).norm() - self.pull_start_m;
            self.state.check.knot_pull_m = c.knot_pull_m.max(pull);
            return;
        }
        let Some(h) = c.holder else {
            self.winding_prev = None;
            return;
        };
        let post = world_from_tip[1 - h].translation.vector;
        let head = self.state.thread[0];
        let (dx, dy, dz) = (head[0] - post.x, head[1] - post.y, head[2] - post.z);
        let rho = dx.hypot(dy);
        if (1e-3..=0.04).contains(&rho) && (-0.04..=0.005).contains(&dz) {
            // The head's own motion about the post where the post is now: a post brought past
            // a still head sweeps the angle between them without wrapping the thread (measured:
            // the receiver arriving at its post pose swept -0.45 turns that the loops then
            // had to make up).
            if let Some(prev) = self.winding_prev {
                let a = dy.atan2(dx);
                let b = (prev[1] - post.y).atan2(prev[0] - post.x);
                let mut d = a - b;
                if d > PI {
                    d -= TAU;
                } else if d < -PI {
                    d += TAU;
                }
                self.winding_rad += d;
            }
            self.winding_prev = Some(head);
        } else {
            self.winding_prev = None;
        }
        self.state.check.thread_loops = self.winding_rad.abs() / TAU;
    }

    fn refresh(&mut self) {
        let tip = self.wire_point(PI);
        self.state.tip_m = [tip.x, tip.y, tip.z];
        self.state.needle = PoseXyzw::from_isometry(&self.world_from_needle);
        let mut any = false;
        for i in 0..WIRE_SAMPLES {
            let phi = PI * i as f64 / (WIRE_SAMPLES - 1) as f64;
            any |= self.inside(&self.wire_point(phi));
        }
        self.state.check.needle_in_tissue = any;
    }

    /// A standard normal sample (Box-Muller on xorshift64*).
    fn gaussian(&mut self) -> f64 {
        let u1 = self.uniform().max(f64::MIN_POSITIVE);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (TAU * u2).cos()
    }

    /// Uniform in [0, 1).
    fn uniform(&mut self) -> f64 {
        let mut x = self.rng;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.rng = x;
        (x.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Images the needle tip (see the module docs) and keeps the result in the state.
    pub fn image_tip(&mut self) -> TipImage {
        let t = self.state.tip_m;
        let sigma = self.params.imaging_noise_m;
        let noise = [self.gaussian(), self.gaussian(), self.gaussian()];
        let measured = if self.state.check.tip_in_tissue {
            None
        } else {
            Some([
                t[0] + sigma * noise[0],
                t[1] + sigma * noise[1],
                t[2] + sigma * noise[2],
            ])
        };
        self.state.imaged_tip_m = measured;
        self.state.images += 1;
        TipImage {
            measured_m: measured,
            true_m: t,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};
    use suture_planner::{StitchGeometry, needle_from_grasp};

    fn plan() -> Plan {
        Plan::default_plan()
    }

    /// The jaw pose that grasps the needle at `grasp` where it is now.
    fn jaw_on(w: &World, grasp: &suture_planner::Grasp) -> Isometry3<f64> {
        w.world_from_needle() * needle_from_grasp(w.radius_m, grasp)
    }

    fn far() -> Isometry3<f64> {
        Isometry3::translation(1.0, 1.0, 1.0)
    }

    #[test]
    fn a_jaw_closing_on_the_wire_attaches_and_one_closing_away_grasps_nothing() {
        let p = plan();
        let mut w = World::new(&p, WorldParams::default(), &[0.6, 0.6]);
        let on = jaw_on(&w, &p.needle.primary_grasp);
        // 2 mm off the wire, within tolerance; 5 mm off, outside; the right place but turned
        // 45 degrees about the jaw axis, outside.
        // (Jaw x is the needle axis: these offsets leave the needle plane.)
        let near = on * Translation3::new(0.002, 0.0, 0.0);
        let off = on * Translation3::new(0.005, 0.0, 0.0);
        let turned = on * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 45f64.to_radians());
        for (pose, attaches) in [(off, false), (turned, false), (near, true)] {
            let mut w = World::new(&p, WorldParams::default(), &[0.6, 0.6]);
            w.update(&[pose, far()], &[0.6, 0.6]);
            w.update(&[pose, far()], &[0.0, 0.6]);
            assert_eq!(w.state().check.held_by[0], attaches, "{pose:?}");
            assert_eq!(
                w.state().check.holder,
                if attaches { Some(0) } else { None }
            );
        }
        // A closed jaw moved onto the needle does not grasp it (no closing).
        w.update(&[far(), far()], &[0.0, 0.0]);
        w.update(&[on, far()], &[0.0, 0.0]);
        assert_eq!(w.state().check.holder, None);
        // The grasp angle is the planned one.
        w.update(&[on, far()], &[0.6, 0.0]);
        w.update(&[on, far()], &[0.0, 0.0]);
        let a = w.state().check.grasp_angle_rad[0];
        assert!((a - p.needle.primary_grasp.angle_rad).abs() < 1e-9, "{a}");
    }

    #[test]
    fn the_needle_moves_rigidly_with_the_holding_jaw() {
        let p = plan();
        let mut w = World::new(&p, WorldParams::default(), &[0.6, 0.6]);
        let on = jaw_on(&w, &p.needle.primary_grasp);
        w.update(&[on, far()], &[0.0, 0.6]);
        let tip_from_needle = on.inverse() * w.world_from_needle();
        // Move and turn the jaw: the needle follows with the same relative pose.
        let moved = Isometry3::from_parts(
            Translation3::new(0.01, 0.02, -0.03),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 0.7),
        ) * on;
        w.update(&[moved, far()], &[0.0, 0.6]);
        let expect = moved * tip_from_needle;
        let got = w.world_from_needle();
        assert!((got.translation.vector - expect.translation.vector).norm() < 1e-12);
        assert!(got.rotation.angle_to(&expect.rotation) < 1e-9);
        // The tip is body angle pi of the moved needle, the radius is kept.
        let tip = Point3::from(w.state().tip_m);
        let centre = Point3::from(got.translation.vector);
        assert!(((tip - centre).norm() - p.needle.radius_m).abs() < 1e-12);
        // Opened with nobody else holding: dropped, stays where it is.
        w.update(&[moved, far()], &[0.6, 0.6]);
        w.update(&[on, far()], &[0.6, 0.6]);
        assert_eq!(w.state().check.holder, None);
        assert!(
            (w.world_from_needle().translation.vector - expect.translation.vector).norm() < 1e-12
        );
    }

    #[test]
    fn handover_only_when_both_hold_and_the_first_opens() {
        let p = plan();
        let mut w = World::new(&p, WorldParams::default(), &[0.6, 0.6]);
        let a = jaw_on(&w, &p.needle.primary_grasp);
        let b = jaw_on(&w, &p.needle.secondary_grasp);
        w.update(&[a, b], &[0.0, 0.6]);
        assert_eq!(w.state().check.holder, Some(0));
        // The secondary opens and closes elsewhere: nothing changes.
        w.update(&[a, far()], &[0.0, 0.0]);
        assert_eq!(w.state().check.held_by, [true, false]);
        w.update(&[a, far()], &[0.0, 0.6]);
        // The secondary closes on the needle: both hold, it still follows the primary.
        w.update(&[a, b], &[0.0, 0.0]);
        assert_eq!(w.state().check.held_by, [true, true]);
        assert_eq!(w.state().check.holder, Some(0));
        assert!(
            (w.state().check.grasp_angle_rad[1] - p.needle.secondary_grasp.angle_rad).abs() < 1e-9
        );
        // The primary opens: handover to the secondary, which now carries it.
        w.update(&[a, b], &[0.6, 0.0]);
        assert_eq!(w.state().check.held_by, [false, true]);
        assert_eq!(w.state().check.holder, Some(1));
        let up = Translation3::new(0.0, 0.0, 0.05);
        let before = *w.world_from_needle();
        w.update(&[far(), up * b], &[0.6, 0.0]);
        let d = w.world_from_needle().translation.vector - before.translation.vector;
        assert!((d - Vector3::new(0.0, 0.0, 0.05)).norm() < 1e-12);
    }

    #[test]
    fn entry_and_exit_points_match_the_stitch_geometry() {
        // Drive the needle about its centre through stitch 4 as the planner does, in 1 mrad
        // steps, the primary holding it: the tip enters at the insertion point and leaves at the
        // exit point (hand-computed: the tip is at body angle pi of the bite frame's needle).
        let p = plan();
        let s = p.stitches[4];
        let g = StitchGeometry::new(&p, s.insertion_cm, s.exit_cm).unwrap();
        let drive = needle_from_grasp(p.needle.radius_m, &p.needle.primary_grasp);
        let mut w = World::new(&p, WorldParams::default(), &[0.6, 0.6]);
        let grasp = w.world_from_needle() * drive;
        w.update(&[grasp, far()], &[0.0, 0.6]);
        assert_eq!(w.state().check.holder, Some(0));
        let (t0, t1) = (g.enter_rad - 0.2, g.exit_rad + p.needle.overshoot_rad);
        let steps = ((t1 - t0) / 1e-3) as usize;
        let mut inside_seen = false;
        for k in 0..=steps {
            let th = t0 + (t1 - t0) * k as f64 / steps as f64;
            w.update(&[g.world_from_needle(th) * drive, far()], &[0.0, 0.6]);
            inside_seen |= w.state().check.tip_in_tissue;
        }
        assert!(inside_seen);
        let c = w.state().check;
        assert!(!c.tip_in_tissue);
        let e = Point3::from(c.entry_m.unwrap());
        let x = Point3::from(c.exit_m.unwrap());
        // Chord error of a 1 mrad step on an 8.5 mm radius: well under 10 um.
        assert!(
            (e - g.insertion_m).norm() < 1e-5,
            "{e} vs {}",
            g.insertion_m
        );
        assert!((x - g.exit_m).norm() < 1e-5, "{x} vs {}", g.exit_m);
        // The needle's tail part is still in the tissue, the thread end stays at the entry.
        assert!(c.needle_in_tissue);
        let end = Point3::from(w.state().thread[THREAD_POINTS - 1]);
        assert!((end - e).norm() < 1e-12);
        // A shallower pass (the centre 4 mm higher) never reaches the surface: no entry.
        let mut w2 = World::new(&p, WorldParams::default(), &[0.6, 0.6]);
        let grasp = w2.world_from_needle() * drive;
        w2.update(&[grasp, far()], &[0.0, 0.6]);
        let lift = Translation3::new(0.0, 0.0, 0.004 + g.radius_m);
        for k in 0..=steps {
            let th = t0 + (t1 - t0) * k as f64 / steps as f64;
            w2.update(
                &[lift * g.world_from_needle(th) * drive, far()],
                &[0.0, 0.6],
            );
        }
        assert_eq!(w2.state().check.entry_m, None);
    }

    #[test]
    fn imaging_noise_has_zero_mean_and_the_configured_std_and_is_seeded() {
        let p = plan();
        let params = WorldParams {
            imaging_noise_m: 1e-3,
            ..WorldParams::default()
        };
        let mut w = World::new(&p, params, &[0.6, 0.6]);
        let truth = w.state().tip_m;
        let n = 20_000;
        let (mut sum, mut sq) = ([0.0; 3], [0.0; 3]);
        for _ in 0..n {
            let m = w.image_tip().measured_m.unwrap();
            for i in 0..3 {
                let e = m[i] - truth[i];
                sum[i] += e;
                sq[i] += e * e;
            }
        }
        for i in 0..3 {
            let mean = sum[i] / n as f64;
            let std = (sq[i] / n as f64 - mean * mean).sqrt();
            // Standard error of the mean: 1e-3 / sqrt(20000) = 7e-6; of the std: 5e-6.
            assert!(mean.abs() < 3e-5, "axis {i}: mean {mean}");
            assert!((std - 1e-3).abs() < 3e-5, "axis {i}: std {std}");
        }
        // Same seed, same sequence.
        let mut a = World::new(&p, params, &[0.6, 0.6]);
        let mut b = World::new(&p, params, &[0.6, 0.6]);
        for _ in 0..5 {
            assert_eq!(a.image_tip(), b.image_tip());
        }
        assert_eq!(a.state().images, 5);
    }

    /// The post swept half-way around a still head winds nothing; the head circling the post
    /// afterwards winds its two loops in full (with the relative angle the sweep took half a
    /// turn off them).
    #[test]
    fn a_post_moving_past_the_thread_winds_nothing() {
        let p = plan();
        let mut w = World::new(&p, WorldParams::default(), &[0.6, 0.6]);
        let on = jaw_on(&w, &p.needle.primary_grasp);
        w.update(&[on, far()], &[0.0, 0.6]);
        let head = w.wire_point(0.0);
        let post_at = |a: f64, r: f64| {
            Isometry3::translation(head.x + r * a.cos(), head.y + r * a.sin(), head.z + 0.01)
        };
        for k in 0..=500 {
            let a = PI * f64::from(k) / 500.0;
            w.update(&[on, post_at(a, 0.015)], &[0.0, 0.0]);
        }
        assert!(w.state().check.thread_loops < 1e-9, "{:?}", w.state().check);
        // The head now circles the post (which stays put) twice, in the sweep's sense.
        let post = post_at(PI, 0.015);
        let c = post.translation.vector;
        let off = on.rotation * (on.inverse() * head).coords;
        for k in 0..=2000 {
            let a = TAU * 2.0 * f64::from(k) / 2000.0;
            let want = Vector3::new(c.x + 0.012 * a.cos(), c.y + 0.012 * a.sin(), head.z);
            let jaw = Isometry3::from_parts(Translation3::from(want - off), on.rotation);
            w.update(&[jaw, post], &[0.0, 0.0]);
        }
        let loops = w.state().check.thread_loops;
        assert!((loops - 2.0).abs() < 0.01, "{loops}");
    }

    #[test]
    fn loops_around_the_other_jaw_and_the_pull_are_counted() {
        let p = plan();
        let mut w = World::new(&p, WorldParams::default(), &[0.6, 0.6]);
        let on = jaw_on(&w, &p.needle.primary_grasp);
        w.update(&[on, far()], &[0.0, 0.6]);
        let rel = on.inverse() * w.wire_point(0.0);
        // The post 3 cm above a point; the jaw circles it twice 1 cm below, keeping orientation.
        let post = Isometry3::translation(0.0, 0.0, 0.15);
        let r = 0.012;
        let n = 2000;
        for k in 0..=n {
            let a = TAU * 2.0 * k as f64 / n as f64;
            let jaw = Isometry3::from_parts(
                Translation3::new(r * a.cos(), r * a.sin(), 0.14),
                on.rotation,
            );
            w.update(&[jaw, post], &[0.0, 0.0]);
        }
        let loops = w.state().check.thread_loops;
        assert!((loops - 2.0).abs() < 0.05, "{loops} (head offset {rel})");
        // The secondary takes the free end and both pull apart.
        let end = Point3::from(w.state().thread[THREAD_POINTS - 1]);
        let at_end = Isometry3::translation(end.x, end.y, end.z + 0.002);
        let jaw = Isometry3::from_parts(Translation3::new(r, 0.0, 0.14), on.rotation);
        w.update(&[jaw, at_end], &[0.0, 0.6]);
        w.update(&[jaw, at_end], &[0.0, 0.0]);
        assert_eq!(w.state().check.thread_end_held_by, Some(1));
        let loops = w.state().check.thread_loops;
        // 5 cm further away from the thread's head.
        let head = Point3::from(w.state().thread[0]);
        let d = (end - head).try_normalize(1e-9).unwrap() * 0.05;
        let away = Translation3::from(d) * at_end;
        for _ in 0..10 {
            w.update(&[jaw, away], &[0.0, 0.0]);
        }
        assert!(w.state().check.knot_pull_m > 0.02, "{:?}", w.state().check);
        // The loop count is frozen after the free end is taken.
        assert!((w.state().check.thread_loops - loops).abs() < 1e-12);
    }
}
