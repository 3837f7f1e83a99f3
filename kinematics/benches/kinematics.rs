//! Criterion benches for kinematics (filled with the kinematics crate).
fn main() {}
