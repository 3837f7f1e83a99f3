// The 3D view of the cell (three.js): both arms posed from streamed joint angles through the
// server's robot model (`GET /api/v1/robot/model`: one URDF for the cell, `robotModel.ts`), or
// from the link frames a server streams, the tissue pad with its incision and stitches, and the needle
// where the server's simulated world says it is (`world` of the telemetry: on its stand, in a
// jaw, in the tissue), with its thread, the last entry/exit points and the imaged tip. Without
// a world the needle is drawn on its stand or in the holder's jaw. World frame: z up, metres.

import * as THREE from "three";
import { OrbitControls } from "three/examples/jsm/controls/OrbitControls.js";

import { get } from "./api";
import { imageToWorld } from "./geometry";
import { poseToMat, translation, type Mat4 } from "./kinematics";
import { CellModel, type RobotModelJson } from "./robotModel";
import type { ArmFrame, ArmName, Plan, PoseXyzw, TaskView, Telemetry, Vec3, WorldFrame } from "./types";

const ARM_COLORS: Record<ArmName, number> = { primary: 0x3b82f6, secondary: 0xf59e0b };

function toMatrix4(m: Mat4): THREE.Matrix4 {
  const r = new THREE.Matrix4();
  r.set(...(m as [number, number, number, number, number, number, number, number, number, number, number, number, number, number, number, number]));
  return r;
}

function poseMatrix(p: PoseXyzw): THREE.Matrix4 {
  const [x, y, z, w] = p.quaternion_xyzw;
  return new THREE.Matrix4().compose(
    new THREE.Vector3(...p.position_m),
    new THREE.Quaternion(x, y, z, w),
    new THREE.Vector3(1, 1, 1),
  );
}

class ArmModel {
  readonly group = new THREE.Group();
  private links: THREE.Mesh[] = [];
  private joints: THREE.Mesh[] = [];
  private jawA: THREE.Mesh;
  private jawB: THREE.Mesh;
  private tipMarker: THREE.Mesh;
  private linkMat: THREE.MeshStandardMaterial;
  private toolMat = new THREE.MeshStandardMaterial({ color: 0x9ca3af, metalness: 0.6, roughness: 0.35 });
  private jointMat = new THREE.MeshStandardMaterial({ color: 0xe5e7eb, roughness: 0.5 });
  private unit = new THREE.CylinderGeometry(1, 1, 1, 16);
  private ball = new THREE.SphereGeometry(1, 16, 12);
  /** Last FK tip (world), to compare with the server's tip pose. */
  tip: THREE.Vector3 | null = null;

  constructor(readonly name: ArmName) {
    this.linkMat = new THREE.MeshStandardMaterial({ color: ARM_COLORS[name], roughness: 0.45, metalness: 0.1 });
    const jaw = new THREE.BoxGeometry(0.002, 0.0015, 0.012);
    this.jawA = new THREE.Mesh(jaw, this.toolMat);
    this.jawB = new THREE.Mesh(jaw, this.toolMat);
    this.tipMarker = new THREE.Mesh(new THREE.SphereGeometry(0.003, 12, 8), new THREE.MeshBasicMaterial({ color: ARM_COLORS[name] }));
    this.group.add(this.jawA, this.jawB, this.tipMarker);
  }

  private ensure(n: number): void {
    while (this.links.length < n) {
      const m = new THREE.Mesh(this.unit, this.linkMat);
      this.links.push(m);
      this.group.add(m);
    }
    while (this.joints.length < n + 1) {
      const j = new THREE.Mesh(this.ball, this.jointMat);
      this.joints.push(j);
      this.group.add(j);
    }
  }

  /** Poses the arm from world positions of its joint frames (base first, tip last). */
  setFrames(points: THREE.Vector3[], tipMatrix: THREE.Matrix4 | null, jaw: number, toolFrom: number): void {
    this.ensure(points.length - 1);
    const up = new THREE.Vector3(0, 1, 0);
    let k = 0;
    for (let i = 0; i + 1 < points.length; i++) {
      const a = points[i]!, b = points[i + 1]!;
      const d = new THREE.Vector3().subVectors(b, a);
      const len = d.length();
      const link = this.links[k]!;
      if (len < 1e-6) continue;
      const tool = i >= toolFrom;
      const r = tool ? 0.004 : i === 0 ? 0.045 : 0.034 - Math.min(i, 7) * 0.002;
      link.visible = true;
      link.material = tool ? this.toolMat : this.linkMat;
      link.position.copy(a).addScaledVector(d, 0.5);
      link.quaternion.setFromUnitVectors(up, d.normalize());
      link.scale.set(r, len, r);
      k++;
    }
    for (let i = k; i < this.links.length; i++) this.links[i]!.visible = false;
    points.forEach((p, i) => {
      const j = this.joints[i]!;
      const r = i >= toolFrom + 1 ? 0.005 : i === 0 ? 0.055 : 0.04 - Math.min(i, 7) * 0.002;
      j.visible = i < points.length - 1;
      j.position.copy(p);
      j.scale.setScalar(r);
    });
    for (let i = points.length; i < this.joints.length; i++) this.joints[i]!.visible = false;
    const tip = points[points.length - 1]!;
    this.tip = tip.clone();
    this.tipMarker.position.copy(tip);
    if (tipMatrix) {
      // Two jaw blades opening about the tool's x axis by the jaw angle, pointing along -z.
      const q = new THREE.Quaternion().setFromRotationMatrix(tipMatrix);
      const open = Math.max(0, Math.min(1, jaw)) / 2;
      for (const [blade, sign] of [[this.jawA, 1], [this.jawB, -1]] as const) {
        const local = new THREE.Quaternion().setFromAxisAngle(new THREE.Vector3(1, 0, 0), sign * open);
        blade.quaternion.copy(q).multiply(local);
        const off = new THREE.Vector3(0, 0, -0.006).applyQuaternion(blade.quaternion);
        blade.position.copy(tip).add(off);
        blade.visible = true;
      }
    }
  }

  dispose(): void {
    this.unit.dispose();
    this.ball.dispose();
    this.linkMat.dispose();
    this.toolMat.dispose();
    this.jointMat.dispose();
  }
}

export class CellView {
  private renderer: THREE.WebGLRenderer;
  private scene = new THREE.Scene();
  private camera: THREE.PerspectiveCamera;
  private controls: OrbitControls;
  private arms: Record<ArmName, ArmModel> = { primary: new ArmModel("primary"), secondary: new ArmModel("secondary") };
  private tissue = new THREE.Group();
  private needle: THREE.Mesh;
  private thread: THREE.Line;
  private entryMark: THREE.Mesh;
  private exitMark: THREE.Mesh;
  private imagedMark: THREE.Mesh;
  private plan: Plan | null = null;
  private model: CellModel | null = null;
  private modelFor = "";
  private frame = 0;
  private dirty = true;
  private ro: ResizeObserver;
  private stitchMarks: THREE.Mesh[] = [];
  /** Largest distance between the browser's FK tip and the server's tip (m), last frame. */
  fkError: number | null = null;

  constructor(private container: HTMLElement) {
    this.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(Math.min(2, window.devicePixelRatio));
    this.renderer.setClearColor(0xf3f4f6);
    container.appendChild(this.renderer.domElement);
    this.camera = new THREE.PerspectiveCamera(40, 1, 0.01, 20);
    this.camera.up.set(0, 0, 1);
    this.camera.position.set(1.55, -1.25, 1.05);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.target.set(0, 0, 0.3);
    this.controls.addEventListener("change", () => (this.dirty = true));
    this.controls.update();

    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x667788, 1.6));
    const sun = new THREE.DirectionalLight(0xffffff, 1.6);
    sun.position.set(1, -1, 2);
    this.scene.add(sun);
    const grid = new THREE.GridHelper(2, 20, 0x9ca3af, 0xd1d5db);
    grid.rotation.x = Math.PI / 2;
    this.scene.add(grid);
    this.scene.add(new THREE.AxesHelper(0.15));
    this.scene.add(this.arms.primary.group, this.arms.secondary.group, this.tissue);

    this.needle = new THREE.Mesh(
      new THREE.TorusGeometry(0.0085, 0.0007, 8, 32, Math.PI),
      new THREE.MeshStandardMaterial({ color: 0x111827, metalness: 0.9, roughness: 0.2 }),
    );
    this.needle.matrixAutoUpdate = false;
    this.scene.add(this.needle);
    // The thread (from the needle's tail), the last entry/exit points and the imaged tip.
    this.thread = new THREE.Line(new THREE.BufferGeometry(), new THREE.LineBasicMaterial({ color: 0x6d28d9 }));
    this.thread.frustumCulled = false;
    this.thread.visible = false;
    const mark = (color: number, r: number) => {
      const m = new THREE.Mesh(new THREE.SphereGeometry(r, 10, 8), new THREE.MeshBasicMaterial({ color }));
      m.visible = false;
      this.scene.add(m);
      return m;
    };
    this.scene.add(this.thread);
    this.entryMark = mark(0x22c55e, 0.0009);
    this.exitMark = mark(0x3b82f6, 0.0009);
    this.imagedMark = mark(0xef4444, 0.0007);

    this.ro = new ResizeObserver(() => this.resize());
    this.ro.observe(container);
    this.resize();
    let last = 0;
    const loop = (now: number) => {
      this.frame = requestAnimationFrame(loop);
      // At most ~30 frames a second: the view follows 100 Hz telemetry without hogging the page.
      if (this.dirty && now - last >= 30) {
        last = now;
        this.dirty = false;
        this.renderer.render(this.scene, this.camera);
      }
    };
    this.frame = requestAnimationFrame(loop);
  }

  private resize(): void {
    const w = Math.max(100, this.container.clientWidth);
    const h = Math.max(100, this.container.clientHeight);
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.dirty = true;
  }

  setPlan(plan: Plan): void {
    this.plan = plan;
    this.needle.geometry.dispose();
    this.needle.geometry = new THREE.TorusGeometry(plan.needle.radius_m, 0.0007, 8, 32, Math.PI);
    void this.loadModel(plan.cell.robot);
    this.tissue.clear();
    const cal = plan.calibration;
    const { width_cm: w, height_cm: hh, thickness_mm } = plan.tissue;
    const thick = thickness_mm / 1000;
    const centre = imageToWorld(cal, [w / 2, hh / 2]);
    const pad = new THREE.Mesh(
      new THREE.BoxGeometry(w / 100, hh / 100, thick),
      new THREE.MeshStandardMaterial({ color: 0xe9a896, roughness: 0.85 }),
    );
    pad.position.set(centre[0], centre[1], centre[2] - thick / 2);
    pad.rotation.z = cal.yaw_rad;
    this.tissue.add(pad);
    const lift = 0.0004;
    const line = (pts: Vec3[], color: number) => {
      const g = new THREE.BufferGeometry().setFromPoints(pts.map((p) => new THREE.Vector3(p[0], p[1], p[2] + lift)));
      this.tissue.add(new THREE.Line(g, new THREE.LineBasicMaterial({ color })));
    };
    line([imageToWorld(cal, plan.incision.start_cm), imageToWorld(cal, plan.incision.end_cm)], 0x7f1d1d);
    const dot = new THREE.SphereGeometry(0.0012, 10, 8);
    const ins = new THREE.MeshBasicMaterial({ color: 0x15803d });
    const ex = new THREE.MeshBasicMaterial({ color: 0x1d4ed8 });
    this.stitchMarks = [];
    plan.stitches.forEach((st) => {
      for (const [p, m] of [[st.insertion_cm, ins], [st.exit_cm, ex]] as const) {
        const w3 = imageToWorld(cal, p);
        const d = new THREE.Mesh(dot, m);
        d.position.set(w3[0], w3[1], w3[2] + lift);
        this.tissue.add(d);
      }
      // The thread of a finished stitch.
      const a = imageToWorld(cal, st.insertion_cm), b = imageToWorld(cal, st.exit_cm);
      const thread = new THREE.Mesh(
        new THREE.CylinderGeometry(0.0005, 0.0005, Math.hypot(b[0] - a[0], b[1] - a[1]), 6),
        new THREE.MeshBasicMaterial({ color: 0x4c1d95 }),
      );
      thread.position.set((a[0] + b[0]) / 2, (a[1] + b[1]) / 2, a[2] + 0.001);
      thread.quaternion.setFromUnitVectors(new THREE.Vector3(0, 1, 0), new THREE.Vector3(b[0] - a[0], b[1] - a[1], 0).normalize());
      thread.visible = false;
      this.tissue.add(thread);
      this.stitchMarks.push(thread);
    });
    this.controls.target.set(centre[0], centre[1], centre[2] + 0.25);
    this.controls.update();
    this.dirty = true;
  }

  /** Fetches the server's model of the cell for `robot` (once per robot). */
  private async loadModel(robot: string): Promise<void> {
    if (this.modelFor === robot) return;
    this.modelFor = robot;
    try {
      const json = await get<RobotModelJson>(`/robot/model?robot=${encodeURIComponent(robot)}`);
      if (this.modelFor === robot) this.setModel(new CellModel(json));
    } catch {
      // Without a model the arms are not drawn (a server without the endpoint, or no robot).
      if (this.modelFor === robot) this.modelFor = "";
    }
  }

  /** The robot model the arms are drawn from. */
  setModel(model: CellModel): void {
    this.model = model;
    this.dirty = true;
  }

  update(t: Telemetry, task: TaskView | null): void {
    if (!this.plan) return;
    let err = 0;
    for (const name of ["primary", "secondary"] as ArmName[]) {
      const a: ArmFrame | undefined = t.arms[name];
      if (!a) continue;
      let points: THREE.Vector3[];
      let toolFrom: number;
      if (Array.isArray(a.frames) && a.frames.length > 1) {
        points = (a.frames as (PoseXyzw | Vec3)[]).map((f) =>
          Array.isArray(f) ? new THREE.Vector3(...f) : new THREE.Vector3(...f.position_m),
        );
        toolFrom = Math.max(0, points.length - 4);
      } else if (this.model?.arms[name]) {
        const mats = this.model.linkFrames(name, a.q);
        points = mats.map((m) => new THREE.Vector3(...translation(m)));
        toolFrom = this.model.arms[name]!.toolFrom;
      } else {
        continue;
      }
      const tipM = a.tip ? poseMatrix(a.tip) : null;
      this.arms[name].setFrames(points, tipM, a.jaw, toolFrom);
      if (a.tip && this.arms[name].tip) {
        err = Math.max(err, this.arms[name].tip!.distanceTo(new THREE.Vector3(...a.tip.position_m)));
      }
    }
    this.fkError = err;
    this.placeNeedle(t, task);
    if (task) this.stitchMarks.forEach((m, i) => (m.visible = i < task.completed_stitches));
    this.dirty = true;
  }

  private placeNeedle(t: Telemetry, task: TaskView | null): void {
    if (!this.plan) return;
    const n = this.plan.needle;
    let m: THREE.Matrix4;
    const w = t.world;
    this.placeWorldMarks(w ?? null);
    if (w) {
      // The server's world: the needle where it is, held or not.
      m = poseMatrix(w.needle);
    } else if (task && (task.needle_holder === "primary" || task.needle_holder === "secondary") && t.arms[task.needle_holder]?.tip) {
      // Held: the grasped point of the wire sits at the jaw (orientation approximated by the jaw's).
      const grasp = task.needle_holder === "primary" ? n.primary_grasp : n.secondary_grasp;
      const tip = poseMatrix(t.arms[task.needle_holder].tip);
      const off = new THREE.Matrix4().makeTranslation(-n.radius_m * Math.cos(grasp.angle_rad), -n.radius_m * Math.sin(grasp.angle_rad), 0);
      m = tip.multiply(off);
    } else {
      m = toMatrix4(poseToMat(n.stand));
    }
    this.needle.matrix.copy(m);
    this.needle.matrixWorldNeedsUpdate = true;
  }

  private placeWorldMarks(w: WorldFrame | null): void {
    const at = (m: THREE.Mesh, p: Vec3 | null | undefined) => {
      m.visible = !!p;
      if (p) m.position.set(p[0], p[1], p[2]);
    };
    at(this.entryMark, w?.entry_m);
    at(this.exitMark, w?.exit_m);
    at(this.imagedMark, w?.imaged_tip_m);
    const pts = w?.thread ?? [];
    this.thread.visible = pts.length > 1;
    if (pts.length > 1) {
      const geo = this.thread.geometry;
      const attr = geo.getAttribute("position") as THREE.BufferAttribute | undefined;
      if (attr && attr.count === pts.length) {
        pts.forEach((p, i) => attr.setXYZ(i, p[0], p[1], p[2]));
        attr.needsUpdate = true;
      } else {
        geo.setFromPoints(pts.map((p) => new THREE.Vector3(p[0], p[1], p[2])));
      }
    }
  }

  dispose(): void {
    cancelAnimationFrame(this.frame);
    this.ro.disconnect();
    this.controls.dispose();
    this.arms.primary.dispose();
    this.arms.secondary.dispose();
    this.renderer.dispose();
    this.renderer.domElement.remove();
  }
}
