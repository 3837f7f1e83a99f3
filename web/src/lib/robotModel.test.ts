// The browser's forward kinematics against the server's, on golden fixtures the Rust tests
// check against the binary (tests/tests/e2e/robot_model.rs; README in that folder): for every
// built-in robot, the served cell URDF, parsed and chained here, must put each arm's tip where
// the plan's base pose times `suture kinematics fk` puts it.
import { describe, expect, it } from "vitest";

import dvrkPsmText from "../../../tests/data/robot_model/dvrk-psm.model.json?raw";
import fkText from "../../../tests/data/robot_model/fk.json?raw";
import pandaText from "../../../tests/data/robot_model/panda.model.json?raw";
import pandaWristText from "../../../tests/data/robot_model/panda-wrist.model.json?raw";
import planText from "../../../tests/data/robot_model/plan_default.json?raw";
import ur3WristText from "../../../tests/data/robot_model/ur3-wrist.model.json?raw";
import { mul, poseToMat, type Mat4 } from "./kinematics";
import { CellModel, chainTo, jointLabels, parseUrdf, type RobotModelJson } from "./robotModel";
import type { ArmName, Plan } from "./types";

interface FkCase {
  q: number[];
  frame: string;
  pose: number[][];
}
const fk = JSON.parse(fkText) as { robots: Record<string, { dof: number; cases: FkCase[] }> };
const plan = JSON.parse(planText) as Plan;
const models: Record<string, RobotModelJson> = {
  panda: JSON.parse(pandaText) as RobotModelJson,
  "panda-wrist": JSON.parse(pandaWristText) as RobotModelJson,
  "ur3-wrist": JSON.parse(ur3WristText) as RobotModelJson,
  "dvrk-psm": JSON.parse(dvrkPsmText) as RobotModelJson,
};
const base: Record<ArmName, Mat4> = {
  primary: poseToMat(plan.cell.primary_base),
  secondary: poseToMat(plan.cell.secondary_base),
};

describe("the served robot model", () => {
  it("has a fixture for every robot of fk.json (panda, panda-wrist, ur3-wrist, dvrk-psm)", () => {
    expect(Object.keys(fk.robots).sort()).toEqual(Object.keys(models).sort());
    expect(Object.keys(models)).toContain("ur3-wrist");
    // The PSM's insertion is a prismatic joint: its fk cases move the tip along the shaft.
    expect(models["dvrk-psm"]!.urdf).toContain('type="prismatic"');
  });

  for (const [robot, json] of Object.entries(models)) {
    it(`${robot}: the browser's tip matches world_from_base * suture kinematics fk (1e-9)`, () => {
      const model = new CellModel(json);
      const cases = fk.robots[robot]!.cases;
      expect(cases.length).toBeGreaterThan(1);
      for (const arm of ["primary", "secondary"] as ArmName[]) {
        expect(model.dof(arm)).toBe(fk.robots[robot]!.dof);
        for (const c of cases) {
          const tip = model.tip(arm, c.q)!;
          const want = mul(base[arm], c.pose.flat());
          tip.forEach((v, i) => expect(Math.abs(v - want[i]!), `${robot} ${arm} [${i}]`).toBeLessThan(1e-9));
        }
      }
    });
  }

  it("draws the instrument thin from the flange on (toolFrom) and not at all on a bare Panda", () => {
    const pw = new CellModel(models["panda-wrist"]!);
    // base, links 1-7, flange (8), then the instrument.
    expect(pw.arms.primary!.toolFrom).toBe(8);
    expect(pw.linkFrames("primary", fk.robots["panda-wrist"]!.cases[0]!.q)).toHaveLength(13);
    expect(new CellModel(models["ur3-wrist"]!).arms.secondary!.toolFrom).toBe(7);
    // A PSM: thin from its insertion stage (the shaft), not only at the jaw.
    const psm = new CellModel(models["dvrk-psm"]!);
    const frames = psm.linkFrames("primary", fk.robots["dvrk-psm"]!.cases[0]!.q);
    expect(psm.arms.primary!.toolFrom).toBeLessThan(frames.length - 3);
    const p = new CellModel(models.panda!);
    expect(p.arms.primary!.toolFrom).toBeGreaterThan(p.linkFrames("primary", fk.robots.panda!.cases[0]!.q).length - 1);
  });
});

describe("jointLabels", () => {
  it("names each arm's joints from the served model, marking prismatic ones in m", () => {
    expect(jointLabels(models["dvrk-psm"]!, "secondary")).toEqual([
      "outer_yaw", "outer_pitch", "outer_insertion (m)", "outer_roll", "outer_wrist_pitch", "outer_wrist_yaw",
    ]);
    const pw = jointLabels(models["panda-wrist"]!, "primary");
    expect(pw).toHaveLength(10);
    expect(pw[0]).toBe("panda_joint1");
    expect(pw.some((l) => l.endsWith("(m)"))).toBe(false);
  });
});

describe("parseUrdf", () => {
  it("reads links, joints, origins and axes, skipping comments and visuals", () => {
    const u = parseUrdf(`<?xml version="1.0"?>
      <!-- a <joint> in a comment -->
      <robot name="r &amp; d">
        <link name="a"><visual><origin xyz="9 9 9" rpy="0 0 0"/></visual></link>
        <link name="b"/>
        <joint name="j" type="revolute">
          <parent link="a"/><child link="b"/>
          <origin xyz="0 0 0.333" rpy="-1.5707963267948966 0 0"/>
          <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/>
        </joint>
        <link name="c"/>
        <joint name="f" type="fixed"><parent link="b"/><child link="c"/></joint>
      </robot>`);
    expect(u.name).toBe("r & d");
    expect(u.links).toEqual(["a", "b", "c"]);
    expect(u.joints.map((j) => [j.name, j.type, j.parent, j.child])).toEqual([
      ["j", "revolute", "a", "b"],
      ["f", "fixed", "b", "c"],
    ]);
    expect(u.joints[0]!.xyz).toEqual([0, 0, 0.333]);
    expect(u.joints[0]!.rpy[0]).toBeCloseTo(-Math.PI / 2, 15);
    expect(u.joints[0]!.axis).toEqual([0, 0, 1]);
    expect(u.joints[1]!.xyz).toEqual([0, 0, 0]);
    expect(chainTo(u, "a", "c").map((j) => j.name)).toEqual(["j", "f"]);
    expect(() => chainTo(u, "c", "a")).toThrow();
  });

  it("refuses a malformed vector and an unbalanced document", () => {
    expect(() => parseUrdf(`<robot><joint name="j"><origin xyz="1 2"/></joint></robot>`)).toThrow();
    expect(() => parseUrdf(`<robot><link name="a">`)).toThrow();
  });
});
