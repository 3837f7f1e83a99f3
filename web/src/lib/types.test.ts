// The UI's hand-written lists against the OpenAPI document they must match (web/openapi.json,
// the checked-in copy of `GET /api/v1/openapi.json`): the primitive kinds, the phases and the
// arms, in order. The document is read as text like the other fixtures (`?raw`: tsc here has the
// vite types, not node's), so the test needs no server.
import { describe, expect, expectTypeOf, it } from "vitest";

import openapiText from "../../openapi.json?raw";
import { ARMS, PHASES, PRIMITIVES, type PrimitiveKind } from "./types";

type Json = null | boolean | number | string | Json[] | { [k: string]: Json };
type Obj = { [k: string]: Json };

const doc = JSON.parse(openapiText) as Obj;
const isObj = (v: Json | undefined): v is Obj => typeof v === "object" && v !== null && !Array.isArray(v);

function schema(name: string): Obj {
  const s = (doc.components as Obj | undefined)?.schemas as Obj | undefined;
  const v = s?.[name];
  if (!isObj(v)) throw new Error(`openapi.json has no components.schemas.${name}`);
  return v;
}

/** The string values of an enum schema, null left out: `enum` directly, or on the member of a
 * `oneOf`/`anyOf`/`allOf` (how OpenAPI 3.1 may spell a nullable enum), or behind a `$ref`. */
function enumOf(s: Json | undefined): string[] {
  if (!isObj(s)) throw new Error(`not a schema: ${JSON.stringify(s)}`);
  if (Array.isArray(s.enum)) return s.enum.filter((v): v is string => typeof v === "string");
  if (typeof s.$ref === "string") return enumOf(schema(s.$ref.replace("#/components/schemas/", "")));
  for (const k of ["oneOf", "anyOf", "allOf"]) {
    const members = s[k];
    if (!Array.isArray(members)) continue;
    for (const m of members) {
      if (isObj(m) && (Array.isArray(m.enum) || typeof m.$ref === "string" || m.oneOf || m.anyOf || m.allOf)) {
        const values = enumOf(m);
        if (values.length) return values;
      }
    }
  }
  throw new Error(`no enum in ${JSON.stringify(s)}`);
}

const property = (name: string, ...path: string[]): Json | undefined =>
  path.reduce<Json | undefined>((s, p) => (isObj(s) && isObj(s.properties) ? s.properties[p] : undefined), schema(name));

/** Every string list given as an `enum` anywhere in the document, with where it is. */
function allEnums(v: Json, at = "#"): { at: string; values: string[] }[] {
  if (Array.isArray(v)) return v.flatMap((x, i) => allEnums(x, `${at}/${i}`));
  if (!isObj(v)) return [];
  const here = Array.isArray(v.enum) ? [{ at, values: v.enum.filter((x): x is string => typeof x === "string") }] : [];
  return here.concat(Object.entries(v).flatMap(([k, x]) => (k === "enum" ? [] : allEnums(x, `${at}/${k}`))));
}

describe("types.ts against openapi.json", () => {
  it("PRIMITIVES is the document's list of primitive kinds (schema PrimitiveKind)", () => {
    expect([...PRIMITIVES]).toEqual(enumOf(schema("PrimitiveKind")));
  });

  it("PHASES is the document's list of phases (schema Phase, what TaskView.phase names)", () => {
    expect(PHASES).toEqual(enumOf(schema("Phase")));
    expect(property("Status", "phase")).toEqual({ $ref: "#/components/schemas/Phase", description: "Current phase." });
  });

  it("ARMS is the document's list of arms (schema ArmName)", () => {
    expect(ARMS).toEqual(enumOf(schema("ArmName")));
  });

  it("every list of primitive kinds or phases in the document is PRIMITIVES or PHASES", () => {
    const lists = allEnums(doc).filter((e) => e.values.includes("localize_tip"));
    expect(lists.length).toBeGreaterThanOrEqual(2);
    for (const { at, values } of lists) {
      expect(values, at).toEqual(values.includes("done") ? PHASES : [...PRIMITIVES]);
    }
  });

  it("PRIMITIVES has exactly the generated primitive kinds", () => {
    // Checked by tsc (src/**/*.test.ts is in tsconfig's include), not at run time.
    expectTypeOf<(typeof PRIMITIVES)[number]>().toEqualTypeOf<PrimitiveKind>();
  });
});
