// The cell's robot model as the server serves it (`GET /api/v1/robot/model`): one URDF for both
// arms, each arm's links prefixed (`primary/panda_link0`) under a `world` link whose fixed joints
// carry the plan's base poses. The 3D view and its forward kinematics come from this URDF, so
// every robot the server knows (panda, panda-wrist, ur3-wrist, dvrk-psm) draws without a copy here.

import { axisAngle, fromXyzRpy, identity, mul, type Mat4 } from "./kinematics";
import type { ArmName, RobotModel, Vec3 } from "./types";

/** One arm of the served model; its `joint_names` are the moving joints in the order of the
 * streamed `q`. */
export type ArmModelJson = RobotModel["arms"][number];

/** The body of `GET /api/v1/robot/model` (schema `RobotModel` of the OpenAPI document). */
export type RobotModelJson = RobotModel;

export type JointType = "fixed" | "revolute" | "continuous" | "prismatic" | "floating" | "planar";

export interface UrdfJoint {
  name: string;
  type: JointType;
  parent: string;
  child: string;
  xyz: Vec3;
  rpy: Vec3;
  axis: Vec3;
}

export interface Urdf {
  name: string;
  links: string[];
  joints: UrdfJoint[];
}

interface Tag {
  name: string;
  attrs: Record<string, string>;
  close: boolean;
  selfClose: boolean;
}

const ENTITIES: Record<string, string> = { amp: "&", lt: "<", gt: ">", quot: '"', apos: "'" };

function unescape(s: string): string {
  return s.replace(/&(amp|lt|gt|quot|apos|#\d+|#x[0-9a-fA-F]+);/g, (_, e: string) =>
    e[0] === "#" ? String.fromCodePoint(e[1] === "x" ? parseInt(e.slice(2), 16) : parseInt(e.slice(1), 10)) : ENTITIES[e]!,
  );
}

/** The element tags of an XML document in order (comments, declarations and text skipped). */
function* tags(xml: string): Generator<Tag> {
  const re = /<!--[\s\S]*?-->|<\?[\s\S]*?\?>|<!\[CDATA\[[\s\S]*?\]\]>|<!DOCTYPE[^>]*>|<(\/?)([A-Za-z_][\w.:-]*)((?:\s+[^\s=/>]+\s*=\s*(?:"[^"]*"|'[^']*'))*)\s*(\/?)>/g;
  const attrRe = /([^\s=/>]+)\s*=\s*(?:"([^"]*)"|'([^']*)')/g;
  for (const m of xml.matchAll(re)) {
    if (m[2] === undefined) continue;
    const attrs: Record<string, string> = {};
    for (const a of (m[3] ?? "").matchAll(attrRe)) attrs[a[1]!] = unescape(a[2] ?? a[3] ?? "");
    yield { name: m[2], attrs, close: m[1] === "/", selfClose: m[4] === "/" };
  }
}

function vec3(s: string | undefined, fallback: Vec3): Vec3 {
  if (s === undefined) return fallback;
  const v = s.trim().split(/\s+/).map(Number);
  if (v.length !== 3 || v.some((x) => !Number.isFinite(x))) throw new Error(`not three numbers: "${s}"`);
  return [v[0]!, v[1]!, v[2]!];
}

/** Links and joints of a URDF (kinematics only: origins, axes, types). */
export function parseUrdf(xml: string): Urdf {
  const out: Urdf = { name: "", links: [], joints: [] };
  let joint: UrdfJoint | null = null;
  let depth = 0;
  let jointDepth = -1;
  for (const t of tags(xml)) {
    if (t.close) {
      depth--;
      if (joint && depth === jointDepth) {
        out.joints.push(joint);
        joint = null;
      }
      continue;
    }
    const d = depth;
    if (!t.selfClose) depth++;
    if (t.name === "robot" && d === 0) out.name = t.attrs.name ?? "";
    else if (t.name === "link" && d === 1) out.links.push(t.attrs.name ?? "");
    else if (t.name === "joint" && d === 1) {
      joint = { name: t.attrs.name ?? "", type: (t.attrs.type ?? "fixed") as JointType, parent: "", child: "", xyz: [0, 0, 0], rpy: [0, 0, 0], axis: [1, 0, 0] };
      jointDepth = d;
      if (t.selfClose) {
        out.joints.push(joint);
        joint = null;
      }
    } else if (joint && d === jointDepth + 1) {
      if (t.name === "parent") joint.parent = t.attrs.link ?? "";
      else if (t.name === "child") joint.child = t.attrs.link ?? "";
      else if (t.name === "origin") {
        joint.xyz = vec3(t.attrs.xyz, [0, 0, 0]);
        joint.rpy = vec3(t.attrs.rpy, [0, 0, 0]);
      } else if (t.name === "axis") joint.axis = vec3(t.attrs.xyz, [1, 0, 0]);
    }
  }
  if (depth !== 0) throw new Error("the URDF's elements are not balanced");
  return out;
}

/** The joints from `root` down to `tip`, root first. */
export function chainTo(urdf: Urdf, root: string, tip: string): UrdfJoint[] {
  const byChild = new Map(urdf.joints.map((j) => [j.child, j]));
  const chain: UrdfJoint[] = [];
  let link = tip;
  while (link !== root) {
    const j = byChild.get(link);
    if (!j || chain.length > urdf.joints.length) throw new Error(`no chain from ${root} to ${tip}`);
    chain.push(j);
    link = j.parent;
  }
  return chain.reverse();
}

function unit(v: Vec3): Vec3 {
  const n = Math.hypot(v[0], v[1], v[2]);
  return n > 0 ? [v[0] / n, v[1] / n, v[2] / n] : v;
}

/** `parent_from_child` of one joint at position `q` (rad, or m for prismatic). */
export function jointTransform(j: UrdfJoint, q: number): Mat4 {
  const origin = fromXyzRpy(j.xyz, j.rpy);
  if (j.type === "revolute" || j.type === "continuous") return mul(origin, axisAngle(unit(j.axis), q));
  if (j.type === "prismatic") {
    const a = unit(j.axis);
    const t = identity();
    t[3] = a[0] * q; t[7] = a[1] * q; t[11] = a[2] * q;
    return mul(origin, t);
  }
  return origin;
}

/** One arm's kinematic chain from the cell's root link to its tip. */
export interface ArmChain {
  arm: ArmModelJson;
  /** `world -> ... -> tip`, root first. */
  joints: UrdfJoint[];
  /** Index into `q` per joint (-1: fixed). */
  qIndex: number[];
  /** Index in `joints` of the joint whose child is the arm's base link. */
  baseAt: number;
  /** Index in the link frames (base = 0) where the instrument starts (thin links from here). */
  toolFrom: number;
}

/** The served model, ready for forward kinematics. */
export class CellModel {
  readonly urdf: Urdf;
  readonly arms: Partial<Record<ArmName, ArmChain>> = {};

  constructor(readonly json: RobotModelJson) {
    this.urdf = parseUrdf(json.urdf);
    for (const arm of json.arms) {
      const joints = chainTo(this.urdf, json.root_link, arm.tip_link);
      const qIndex = joints.map((j) => (j.type === "fixed" ? -1 : arm.joint_names.indexOf(j.name)));
      const missing = joints.find((j, i) => j.type !== "fixed" && qIndex[i]! < 0);
      if (missing) throw new Error(`joint ${missing.name} is not in ${arm.arm}'s joint_names`);
      const baseAt = joints.findIndex((j) => j.child === arm.base_link);
      if (baseAt < 0) throw new Error(`${arm.base_link} is not on the chain to ${arm.tip_link}`);
      // Link frames are [base, child of joints[baseAt + 1], ...]; the instrument's first link
      // (instrument_*, or a PSM's insertion stage, outer_insertion*) starts at its parent (the
      // flange, the PSM's pitch link), so the segment from there is thin.
      const links = joints.slice(baseAt + 1).map((j) => j.child.slice(arm.prefix.length));
      const first = links.findIndex(
        (l) => l.startsWith("instrument") || l.startsWith("tool") || l.startsWith("outer_insertion"),
      );
      const toolFrom = first < 0 ? links.length + 1 : first;
      this.arms[arm.arm] = { arm, joints, qIndex, baseAt, toolFrom };
    }
  }

  get robot(): string {
    return this.json.robot;
  }

  /** Number of moving joints of an arm. */
  dof(arm: ArmName): number {
    return this.arms[arm]?.arm.joint_names.length ?? 0;
  }

  /**
   * World transforms of the arm's base link and of every link after it down to the tip (the
   * tip last), at joint angles `q` (the streamed order). Unknown arms give nothing.
   */
  linkFrames(arm: ArmName, q: readonly number[]): Mat4[] {
    const c = this.arms[arm];
    if (!c) return [];
    const out: Mat4[] = [];
    let t = identity();
    c.joints.forEach((j, i) => {
      const k = c.qIndex[i]!;
      t = mul(t, jointTransform(j, k >= 0 ? (q[k] ?? 0) : 0));
      if (i >= c.baseAt) out.push(t);
    });
    return out;
  }

  /** `world_from_tip` at `q`. */
  tip(arm: ArmName, q: readonly number[]): Mat4 | null {
    const f = this.linkFrames(arm, q);
    return f.length ? f[f.length - 1]! : null;
  }
}

/** The labels of an arm's joints for plots: each joint's name without the arm prefix, with
 * "(m)" after a prismatic one (a dVRK PSM's `outer_insertion`; the others are in rad). */
export function jointLabels(model: RobotModelJson, arm: ArmName): string[] {
  const a = model.arms.find((x) => x.arm === arm);
  if (!a) return [];
  const types = new Map(parseUrdf(model.urdf).joints.map((j) => [j.name, j.type]));
  return a.joint_names.map((n) => {
    const short = n.startsWith(a.prefix) ? n.slice(a.prefix.length) : n;
    return types.get(n) === "prismatic" ? `${short} (m)` : short;
  });
}
