#!/usr/bin/env node
// `npm run check:api`: fails when the checked-in src/lib/api.gen.ts is not what `npm run gen:api`
// makes from openapi.json now. It runs the `gen:api` command of package.json (the one place its
// flags are kept) with the output sent to a temporary file, then compares. Offline and fast.

import { execFileSync } from "node:child_process";
import { mkdtempSync, readFileSync, rmSync } from "node:fs";
import { createRequire } from "node:module";
import { tmpdir } from "node:os";
import { dirname, join, resolve } from "node:path";
import { fileURLToPath } from "node:url";

const web = resolve(dirname(fileURLToPath(import.meta.url)), "..");
class Failure extends Error {}
const fail = (msg) => {
  throw new Failure(msg);
};

const gen = JSON.parse(readFileSync(join(web, "package.json"), "utf8")).scripts?.["gen:api"];
const args = typeof gen === "string" ? gen.trim().split(/\s+/) : [];
const out = args.findIndex((a) => a === "-o" || a === "--output");
if (args[0] !== "openapi-typescript" || out < 0 || out + 1 >= args.length) {
  console.error(`check:api: expected package.json "gen:api" to be "openapi-typescript <input> [flags] -o <file>", found ${JSON.stringify(gen)}`);
  process.exit(1);
}
const target = resolve(web, args[out + 1]);

const require = createRequire(import.meta.url);
const pkgJson = require.resolve("openapi-typescript/package.json");
const cli = join(dirname(pkgJson), require(pkgJson).bin["openapi-typescript"]);

const tmp = mkdtempSync(join(tmpdir(), "suture-check-api-"));
try {
  const fresh = join(tmp, "api.gen.ts");
  const cliArgs = [...args.slice(1, out + 1), fresh, ...args.slice(out + 2)];
  try {
    execFileSync(process.execPath, [cli, ...cliArgs], { cwd: web, stdio: ["ignore", "pipe", "pipe"] });
  } catch (e) {
    fail(`openapi-typescript failed:\n${e.stderr?.toString() ?? ""}${e.stdout?.toString() ?? ""}`);
  }
  let current;
  try {
    current = readFileSync(target, "utf8");
  } catch {
    fail(`${args[out + 1]} is missing: run \`npm run gen:api\` in web/ and commit the result`);
  }
  const expected = readFileSync(fresh, "utf8");
  if (current !== expected) {
    const a = current.split("\n"), b = expected.split("\n");
    let i = 0;
    while (i < a.length && i < b.length && a[i] === b[i]) i++;
    fail(
      `${args[out + 1]} is stale: it differs from what ${args[1]} gives from line ${i + 1}:\n` +
        `  checked in: ${JSON.stringify(a[i] ?? "<end of file>")}\n` +
        `  generated:  ${JSON.stringify(b[i] ?? "<end of file>")}\n` +
        `run \`npm run gen:api\` in web/ and commit the result`,
    );
  }
  console.log(`check:api: ${args[out + 1]} is current with ${args[1]}`);
} catch (e) {
  if (!(e instanceof Failure)) throw e;
  console.error(`check:api: ${e.message}`);
  process.exitCode = 1;
} finally {
  rmSync(tmp, { recursive: true, force: true });
}
