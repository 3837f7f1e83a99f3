//! Shared helpers: a deterministic RNG and random in-limit configurations.

use suture_kinematics::Robot;

pub struct Rng(pub u64);

impl Rng {
    pub fn unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A random configuration inside the limits, `margin` rad away from each limit.
pub fn random_q(robot: &Robot, rng: &mut Rng, margin: f64) -> Vec<f64> {
    robot
        .limits()
        .iter()
        .map(|l| l.lower + margin + rng.unit() * (l.upper - l.lower - 2.0 * margin))
        .collect()
}

pub const ROBOTS: [&str; 3] = ["panda", "panda-wrist", "ur3-wrist"];
