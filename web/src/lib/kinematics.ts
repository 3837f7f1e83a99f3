// Forward kinematics of the built-in arms, for drawing them in the 3D view from streamed joint
// angles. The chains are the URDFs of kinematics/urdf/ (origin xyz + rpy, then a rotation about
// the joint axis); the server's `tip` pose is the reference the monitor checks against.

import type { Pose, Vec3 } from "./types";

/** Row-major 4x4 homogeneous transform. */
export type Mat4 = number[];

interface JointDef {
  name: string;
  xyz: Vec3;
  rpy: Vec3;
  /** Rotation axis; null for a fixed joint. */
  axis: Vec3 | null;
}

const H = Math.PI / 2;

const PANDA: JointDef[] = [
  { name: "panda_joint1", xyz: [0, 0, 0.333], rpy: [0, 0, 0], axis: [0, 0, 1] },
  { name: "panda_joint2", xyz: [0, 0, 0], rpy: [-H, 0, 0], axis: [0, 0, 1] },
  { name: "panda_joint3", xyz: [0, -0.316, 0], rpy: [H, 0, 0], axis: [0, 0, 1] },
  { name: "panda_joint4", xyz: [0.0825, 0, 0], rpy: [H, 0, 0], axis: [0, 0, 1] },
  { name: "panda_joint5", xyz: [-0.0825, 0.384, 0], rpy: [-H, 0, 0], axis: [0, 0, 1] },
  { name: "panda_joint6", xyz: [0, 0, 0], rpy: [H, 0, 0], axis: [0, 0, 1] },
  { name: "panda_joint7", xyz: [0.088, 0, 0], rpy: [H, 0, 0], axis: [0, 0, 1] },
  { name: "panda_flange_joint", xyz: [0, 0, 0.107], rpy: [0, 0, 0], axis: null },
];

const INSTRUMENT: JointDef[] = [
  { name: "instrument_roll", xyz: [0, 0, 0], rpy: [0, 0, 0], axis: [0, 0, 1] },
  { name: "instrument_pitch", xyz: [0, 0, 0.4162], rpy: [0, 0, 0], axis: [0, 1, 0] },
  { name: "instrument_yaw", xyz: [0, 0, 0.0091], rpy: [0, 0, 0], axis: [1, 0, 0] },
  { name: "tool_tip_joint", xyz: [0, 0, 0.0102], rpy: [0, 0, 0], axis: null },
];

export const CHAINS: Record<string, JointDef[]> = {
  panda: PANDA,
  "panda-wrist": [...PANDA, ...INSTRUMENT],
};

/** Number of moving joints of a chain. */
export function dof(robot: string): number {
  return (CHAINS[robot] ?? []).filter((j) => j.axis).length;
}

export function identity(): Mat4 {
  return [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1];
}

export function mul(a: Mat4, b: Mat4): Mat4 {
  const r = new Array<number>(16).fill(0);
  for (let i = 0; i < 4; i++)
    for (let j = 0; j < 4; j++) {
      let s = 0;
      for (let k = 0; k < 4; k++) s += a[i * 4 + k]! * b[k * 4 + j]!;
      r[i * 4 + j] = s;
    }
  return r;
}

/** R = Rz(yaw) Ry(pitch) Rx(roll), with translation. */
export function fromXyzRpy(xyz: Vec3, rpy: Vec3): Mat4 {
  const [r, p, y] = rpy;
  const cr = Math.cos(r), sr = Math.sin(r);
  const cp = Math.cos(p), sp = Math.sin(p);
  const cy = Math.cos(y), sy = Math.sin(y);
  return [
    cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr, xyz[0],
    sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr, xyz[1],
    -sp, cp * sr, cp * cr, xyz[2],
    0, 0, 0, 1,
  ];
}

/** Rotation by `angle` about a unit axis (Rodrigues). */
export function axisAngle(axis: Vec3, angle: number): Mat4 {
  const [x, y, z] = axis;
  const c = Math.cos(angle), s = Math.sin(angle), t = 1 - c;
  return [
    t * x * x + c, t * x * y - s * z, t * x * z + s * y, 0,
    t * x * y + s * z, t * y * y + c, t * y * z - s * x, 0,
    t * x * z - s * y, t * y * z + s * x, t * z * z + c, 0,
    0, 0, 0, 1,
  ];
}

export const translation = (m: Mat4): Vec3 => [m[3]!, m[7]!, m[11]!];

export function poseToMat(p: Pose): Mat4 {
  return fromXyzRpy(p.position_m, p.rpy_rad);
}

/**
 * World transforms of the base and of every joint frame (after each joint's own rotation), the
 * last being the tool tip (or the flange for `panda`). Unknown robots give just the base.
 */
export function forwardKinematics(robot: string, base: Mat4, q: readonly number[]): Mat4[] {
  const chain = CHAINS[robot];
  const out: Mat4[] = [base];
  if (!chain) return out;
  let t = base;
  let i = 0;
  for (const j of chain) {
    t = mul(t, fromXyzRpy(j.xyz, j.rpy));
    if (j.axis) {
      t = mul(t, axisAngle(j.axis, q[i] ?? 0));
      i++;
    }
    out.push(t);
  }
  return out;
}

/** Unit quaternion [x, y, z, w] of a rotation matrix (Shepperd). */
export function quatOf(m: Mat4): [number, number, number, number] {
  const [m00, m01, m02, , m10, m11, m12, , m20, m21, m22] = m as [
    number, number, number, number, number, number, number, number, number, number, number,
  ];
  const tr = m00 + m11 + m22;
  let x: number, y: number, z: number, w: number;
  if (tr > 0) {
    const s = Math.sqrt(tr + 1) * 2;
    w = s / 4; x = (m21 - m12) / s; y = (m02 - m20) / s; z = (m10 - m01) / s;
  } else if (m00 > m11 && m00 > m22) {
    const s = Math.sqrt(1 + m00 - m11 - m22) * 2;
    w = (m21 - m12) / s; x = s / 4; y = (m01 + m10) / s; z = (m02 + m20) / s;
  } else if (m11 > m22) {
    const s = Math.sqrt(1 + m11 - m00 - m22) * 2;
    w = (m02 - m20) / s; x = (m01 + m10) / s; y = s / 4; z = (m12 + m21) / s;
  } else {
    const s = Math.sqrt(1 + m22 - m00 - m11) * 2;
    w = (m10 - m01) / s; x = (m02 + m20) / s; y = (m12 + m21) / s; z = s / 4;
  }
  return [x, y, z, w];
}
