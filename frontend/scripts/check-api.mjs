// Fails when src/lib/schema.d.ts is not what openapi-typescript makes of src/lib/openapi.json (the server's
// schema, which tests/api/test_openapi_client.py keeps in step with the server): run `make api`.
import { execFileSync } from "node:child_process";
import { mkdtempSync, readFileSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";

const front = join(dirname(fileURLToPath(import.meta.url)), "..");
const tmp = mkdtempSync(join(tmpdir(), "btfscan-api-"));
const fresh = join(tmp, "schema.d.ts");
execFileSync(join(front, "node_modules", ".bin", "openapi-typescript"), [join(front, "src/lib/openapi.json"), "-o", fresh], { stdio: "ignore" });
const same = readFileSync(fresh, "utf8") === readFileSync(join(front, "src/lib/schema.d.ts"), "utf8");
rmSync(tmp, { recursive: true, force: true });
if (!same) {
  console.error("frontend/src/lib/schema.d.ts is stale: run `make api` and commit the result");
  process.exit(1);
}
console.log("the API client's types match the server's schema");
