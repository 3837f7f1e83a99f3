// The planner's default plan (planner/src/plan.rs `Plan::default_plan`), for unit tests and as
// the editor's starting point before the server's plan has arrived.

import { layoutCount } from "./geometry";
import type { Plan } from "./types";

export function defaultPlan(): Plan {
  const radius = 0.0085;
  const half = 0.01 / 2;
  // insertion_start_angle(radius, 1 cm): the needle's body rotation with its tip on the point.
  const alpha = Math.atan2(Math.sqrt(radius * radius - half * half), half);
  const plan: Plan = {
    version: 1,
    cell: {
      robot: "panda-wrist",
      primary_base: { position_m: [0, -0.3, 0], rpy_rad: [0, 0, Math.PI / 2] },
      secondary_base: { position_m: [0, 0.3, 0], rpy_rad: [0, 0, -Math.PI / 2] },
    },
    tissue: { width_cm: 12, height_cm: 8, thickness_mm: 10 },
    calibration: { origin_m: [-0.06, 0.04, 0.12], yaw_rad: 0, px_per_cm: 50 },
    incision: { start_cm: [1, 4], end_cm: [11, 4] },
    needle: {
      radius_m: radius,
      // world_from_needle = [y z x] basis * Rz(alpha) as roll-pitch-yaw.
      stand: { position_m: [0.08, -0.06, 0.15], rpy_rad: [Math.PI / 2, -alpha, Math.PI / 2] },
      primary_grasp: { angle_rad: (30 * Math.PI) / 180, tilt_rad: 0 },
      secondary_grasp: { angle_rad: (160 * Math.PI) / 180, tilt_rad: 0 },
      overshoot_rad: (30 * Math.PI) / 180,
    },
    assignment: { driver: "primary", receiver: "secondary" },
    grid_cm: 0.5,
    bite_cm: 0.5,
    insert_on_left: true,
    stitches: [],
  };
  plan.stitches = layoutCount(plan, 10);
  return plan;
}
