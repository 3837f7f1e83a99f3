//! Forward kinematics (11)-(13), the geometric Jacobian and its analytic Hessian.

use crate::error::{Error, Result, check_vector};
use crate::linalg::cross;
use crate::robot::{Axis, Robot};
use crate::workspace::Workspace;

impl Robot {
    pub(crate) fn check_ws(&self, q: &[f64], ws: &Workspace) -> Result<()> {
        if ws.robot_id != self.id {
            return Err(Error::WorkspaceMismatch);
        }
        check_vector("q", q, self.dof())
    }

    /// Forward kinematics (11): `base_from_tip = prod_i T_i^{i-1}(q_i)` with each link transform
    /// (13) built from the URDF origin and the joint rotation. Fills every joint frame and the
    /// tip in `ws`; returns the tip pose.
    ///
    /// # Errors
    /// [`Error::WorkspaceMismatch`], [`Error::WrongLength`], [`Error::NotFinite`]. Limits are
    /// not checked here (FK of any angle is well defined); use [`Robot::check_limits`].
    pub fn forward<'w>(&self, q: &[f64], ws: &'w mut Workspace) -> Result<&'w crate::Transform> {
        self.check_ws(q, ws)?;
        self.fk_unchecked(q, ws);
        Ok(&ws.tip)
    }

    /// FK without validation; `q` and `ws` must fit this model.
    #[inline]
    pub(crate) fn fk_unchecked(&self, q: &[f64], ws: &mut Workspace) {
        self.fk_unchecked_from(&crate::Transform::identity(), q, ws);
    }

    /// FK without validation starting from `x_from_base` instead of the identity: the frames,
    /// axes and tip in `ws` come out in frame `x` (the collision cell passes `world_from_base`).
    pub(crate) fn fk_unchecked_from(
        &self,
        x_from_base: &crate::Transform,
        q: &[f64],
        ws: &mut Workspace,
    ) {
        let mut r = x_from_base.rotation;
        let mut p = x_from_base.translation;
        for (i, j) in self.joints.iter().enumerate() {
            p += r * j.origin.translation;
            if !j.origin_rot_identity {
                r *= j.origin.rotation;
            }
            let (s, c) = (j.sign * q[i]).sin_cos();
            // r <- r * Rot(axis, angle), updating only the columns that change.
            let axis_world = match j.axis {
                Axis::Z => {
                    let c0 = r.column(0).into_owned();
                    let c1 = r.column(1).into_owned();
                    r.set_column(0, &(c0 * c + c1 * s));
                    r.set_column(1, &(c1 * c - c0 * s));
                    r.column(2).into_owned() * j.sign
                }
                Axis::Y => {
                    let c0 = r.column(0).into_owned();
                    let c2 = r.column(2).into_owned();
                    r.set_column(0, &(c0 * c - c2 * s));
                    r.set_column(2, &(c0 * s + c2 * c));
                    r.column(1).into_owned() * j.sign
                }
                Axis::X => {
                    let c1 = r.column(1).into_owned();
                    let c2 = r.column(2).into_owned();
                    r.set_column(1, &(c1 * c + c2 * s));
                    r.set_column(2, &(c2 * c - c1 * s));
                    r.column(0).into_owned() * j.sign
                }
                Axis::General(a) => {
                    let world = r * a;
                    r *= crate::transform::exp_so3(&(a * (j.sign * q[i])));
                    world
                }
            };
            ws.frames[i].rotation = r;
            ws.frames[i].translation = p;
            ws.axes[i] = [axis_world[0], axis_world[1], axis_world[2]];
        }
        ws.tip.translation = p + r * self.tip_offset.translation;
        ws.tip.rotation = r * self.tip_offset.rotation;
    }

    /// Geometric Jacobian of the tip (with FK first): column i is `[z_i x (p_tip - p_i); z_i]`
    /// for revolute joint i with world axis `z_i` at `p_i` (SPEC 3: linear velocity of the tip
    /// origin and angular velocity, base axes). Read it with [`Workspace::jacobian`].
    ///
    /// # Errors
    /// As [`Robot::forward`].
    pub fn jacobian(&self, q: &[f64], ws: &mut Workspace) -> Result<()> {
        self.check_ws(q, ws)?;
        self.fk_unchecked(q, ws);
        self.jacobian_from_fk(ws);
        Ok(())
    }

    pub(crate) fn jacobian_from_fk(&self, ws: &mut Workspace) {
        let pt = ws.tip.translation;
        for i in 0..ws.n {
            let z = ws.axes[i];
            let pi = ws.frames[i].translation;
            let d = [pt[0] - pi[0], pt[1] - pi[1], pt[2] - pi[2]];
            let v = cross(&z, &d);
            ws.jacobian[i] = [v[0], v[1], v[2], z[0], z[1], z[2]];
        }
    }

    /// Analytic Jacobian Hessian (Haviland & Corke, "Manipulator Differential Kinematics" II),
    /// after [`Robot::jacobian`] of the same `q` (it reuses that Jacobian). For revolute joints,
    /// with `w_k` the angular and `v_k` the linear column k:
    /// `dJ_j/dq_i = [w_a x v_b ; (i < j) ? w_i x w_j : 0]`, `a = min(i, j)`, `b = max(i, j)`.
    /// O(n^2) cross products, 6 x n x n values, read with [`Workspace::hessian_at`].
    ///
    /// # Errors
    /// As [`Robot::forward`].
    pub fn hessian(&self, q: &[f64], ws: &mut Workspace) -> Result<()> {
        self.jacobian(q, ws)?;
        self.hessian_from_jacobian(ws);
        Ok(())
    }

    pub(crate) fn hessian_from_jacobian(&self, ws: &mut Workspace) {
        let n = ws.n;
        for i in 0..n {
            let wi = ws.axes[i];
            for j in i..n {
                let cj = ws.jacobian[j];
                let wj = [cj[3], cj[4], cj[5]];
                let vj = [cj[0], cj[1], cj[2]];
                let lin = cross(&wi, &vj);
                let ang = if j > i { cross(&wi, &wj) } else { [0.0; 3] };
                ws.hessian[i * n + j] = [lin[0], lin[1], lin[2], ang[0], ang[1], ang[2]];
                if j > i {
                    // dJ_i/dq_j: linear part w_i x v_j (symmetric), angular part zero.
                    ws.hessian[j * n + i] = [lin[0], lin[1], lin[2], 0.0, 0.0, 0.0];
                }
            }
        }
    }
}
