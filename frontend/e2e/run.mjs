// Browser tests: a real server on the simulated rig (time scale 0) and Debian's Chromium driven by
// playwright-core. Run by `make test` (npm run e2e). Screenshots of every view go to test-results/.
import assert from "node:assert/strict";
import { execFileSync, spawn } from "node:child_process";
import { mkdirSync, mkdtempSync, readFileSync, rmSync, statSync, writeFileSync } from "node:fs";
import { createServer } from "node:net";
import { tmpdir } from "node:os";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";
import { chromium } from "playwright-core";

const here = dirname(fileURLToPath(import.meta.url));
const root = join(here, "..", "..");
const btfscan = process.env.BTFSCAN_EXE ?? join(root, ".venv", "bin", "btfscan");
const results = join(here, "..", "test-results");
const CHROMIUM_FLAGS = [
  "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
  "--disable-background-networking", "--disable-component-update", "--disable-sync",
];

function freePort() {
  return new Promise((resolve) => {
    const s = createServer();
    s.listen(0, "127.0.0.1", () => {
      const { port } = s.address();
      s.close(() => resolve(port));
    });
  });
}

async function startServer(work) {
  const db = `sqlite:///${join(work, "e2e.db")}`;
  execFileSync(btfscan, ["db", "--url", db, "upgrade"]);
  const key = (role) => execFileSync(btfscan, ["keys", "--url", db, "create", "--role", role]).toString().trim().split("\n").pop();
  const keys = { operator: key("operator"), viewer: key("viewer"), admin: key("admin") };
  const config = join(work, "rigs.toml");
  writeFileSync(config, [
    '[[rig]]', 'name = "sim"', "exposures_ms = [0.25, 1, 4]",
    "[rig.stage]", 'kind = "simulated"', "time_scale = 0",
    "[rig.camera]", 'kind = "virtual"', 'material = "green-resin"', "size = 64", "",
    // a second rig in camera mode: it calibrates itself at its first scan (after "sim" in name order, so the
    // form's first rig stays "sim")
    '[[rig]]', 'name = "vision"', "exposures_ms = [0.25, 1, 4, 16, 64]",
    "[rig.stage]", 'kind = "simulated"', "time_scale = 0",
    "[rig.camera]", 'kind = "virtual"', 'mode = "camera"', 'material = "green-resin"', "size = 64", "",
    // the tutorial's rig for the docs' screenshots: motion at a fifth of real time, so a scan is seen running
    // a rig at a fiftieth of real motion: a long scan's samples arrive one by one, as a watching page sees them
    '[[rig]]', 'name = "watch"', "exposures_ms = [0.25, 1, 4]",
    "[rig.stage]", 'kind = "simulated"', "time_scale = 0.02",
    "[rig.camera]", 'kind = "virtual"', 'material = "green-resin"', "size = 64", "",
    '[[rig]]', 'name = "tour"', "exposures_ms = [0.25, 1, 4, 16, 64]",
    "[rig.stage]", 'kind = "simulated"', "time_scale = 0.2",
    "[rig.camera]", 'kind = "virtual"', 'material = "green-resin"', "size = 128", "",
  ].join("\n"));
  const port = await freePort();
  const launch = async () => {
    const server = spawn(btfscan, ["serve", "--port", String(port), "--url", db, "--archive", join(work, "archive"),
      "--config", config, "--log-level", "warning"], { stdio: ["ignore", "inherit", "inherit"] });
    await up(`http://127.0.0.1:${port}`);
    return server;
  };
  return { server: await launch(), launch, base: `http://127.0.0.1:${port}`, keys };
}

async function up(base) {
  for (let i = 0; ; i++) {
    try {
      const r = await fetch(`${base}/api/health`);
      if (r.ok) break;
    } catch {
      /* not up yet */
    }
    if (i > 300) throw new Error("the server did not start");
    await new Promise((r) => setTimeout(r, 100));
  }
}

async function stopServer(server) {
  const exited = new Promise((r) => server.on("exit", r));
  server.kill("SIGTERM");
  await exited;
}

function pngSize(bytes) {
  assert.deepEqual([...bytes.subarray(0, 8)], [137, 80, 78, 71, 13, 10, 26, 10], "the file is not a PNG");
  return { width: bytes.readUInt32BE(16), height: bytes.readUInt32BE(20) };
}

const work = mkdtempSync(join(tmpdir(), "btfscan-e2e-"));
mkdirSync(results, { recursive: true });
let { server, launch, base, keys } = await startServer(work);
const context = await chromium.launchPersistentContext(join(work, "profile"), {
  executablePath: process.env.CHROMIUM ?? "/usr/bin/chromium",
  args: CHROMIUM_FLAGS,
  viewport: { width: 1280, height: 900 },
  acceptDownloads: true,
});
const problems = [];
let expected = null; // a console error a step provokes on purpose (the browser logs a refused request)
const page = context.pages()[0] ?? (await context.newPage());
page.on("console", (m) => {
  if (m.type() === "error" && !(expected && expected.test(m.text()))) problems.push(`console (${current}): ${m.text()} ${m.location()?.url ?? ""}`);
});
page.on("pageerror", (e) => problems.push(`page error: ${e.message}`));
page.on("dialog", (d) => d.accept());
const sockets = []; // every WebSocket the pages open: none may carry the key in its URL
page.on("websocket", (ws) => sockets.push(ws.url())); // "Revoke ...?", "Cancel ...?": the steps mean it
const addresses = []; // every request's address and every console line: none may carry a key
page.on("request", (q) => addresses.push(q.url()));
page.on("console", (m) => addresses.push(`console: ${m.text()}`));
const shot = (name) => page.screenshot({ path: join(results, `${name}.png`), fullPage: true });
// the docs' screenshots (the tutorial's, the README's): the window as a user sees it; `make screenshots` copies
// them into docs/img/screens, and tests/test_docs.py checks that every picture there is one taken here
mkdirSync(join(results, "docs"), { recursive: true });
const docShot = (name) => page.screenshot({ path: join(results, "docs", `${name}.png`) });
let failed = false;
let current = ""; // the step running, for the console errors it causes

// a step that has not ended after `limit` ms fails (what it still waits for is left to fail on its own): a wait
// that can never end, behind a step that failed, does not hold up the run until CI gives up on it
async function step(name, fn, limit = 240000) {
  const started = performance.now();
  current = name;
  let timer;
  try {
    const running = fn();
    running.catch(() => {}); // after the limit, its own failure is no one's
    const late = new Promise((_, fail) => (timer = setTimeout(() => fail(new Error(`not done after ${limit / 1000} s`)), limit)));
    await Promise.race([running, late]);
    console.log(`ok   ${name} (${((performance.now() - started) / 1000).toFixed(1)} s)`);
  } catch (e) {
    failed = true;
    console.log(`FAIL ${name}\n${e.stack ?? e}`);
    await shot(`failed-${name.replace(/\W+/g, "-")}`).catch(() => {});
  } finally {
    clearTimeout(timer);
  }
}

/** Ask `read()` every `every` ms until `done(answer)`; the last answer, or a failure naming `what` after `ms`. */
async function until(read, done, what, ms = 60000, every = 200) {
  for (const end = performance.now() + ms; ; await new Promise((w) => setTimeout(w, every))) {
    const answer = await read();
    if (done(answer)) return answer;
    assert.ok(performance.now() < end, `${what}: not so after ${ms / 1000} s (${JSON.stringify(answer).slice(0, 300)})`);
  }
}

/** The scan id a job page shows (its heading "Scan N: ..."). */
async function scanIdOf(page) {
  const heading = await page.getByRole("heading", { name: /^Scan \d+:/ }).textContent();
  return Number(heading.match(/^Scan (\d+):/)[1]);
}

async function useKey(key) {
  await page.goto(`${base}/#/keys`);
  await page.getByTestId("key").fill(key);
  await page.getByTestId("save-key").click();
}

async function fillScan(n) {
  await page.goto(`${base}/#/new`);
  await page.getByTestId("material-mode").waitFor(); // the rigs are in: a simulated one offers its materials
  await page.getByTestId("material").selectOption("green-resin"); // the simulated rig renders what it offers
  await page.getByTestId("start").fill("-30");
  await page.getByTestId("stop").fill("30");
  await page.getByTestId("resolution").fill("2");
  await page.getByTestId("n").fill(String(n));
}

let jobUrl = "";
let hemisphereUrl = ""; // a hemisphere scan's page, and a comparison: axe looks at them too
let compareUrl = "";
await step("an operator key is taken and its role shown", async () => {
  await useKey(keys.operator);
  await page.getByTestId("role").filter({ hasText: "role operator" }).waitFor();
  await shot("keys");
});

await step("submit a scan through the form and watch it reach 100 % with n points on the plot", async () => {
  await fillScan(6);
  await page.getByTestId("estimate").waitFor();
  await shot("new-scan");
  await page.getByTestId("submit").click();
  await page.waitForURL(/#\/job\/\d+/);
  jobUrl = page.url();
  await page.getByTestId("job-state").filter({ hasText: "completed" }).waitFor({ timeout: 60000 });
  await page.getByTestId("job-done").filter({ hasText: "6 / 6 samples (100 %)" }).waitFor();
  await page.getByTestId("notice").filter({ hasText: /^Scan \d+ \(green-resin\) on rig sim is complete\./ }).waitFor();
  await page.waitForFunction(() => document.title === "btfscan"); // nothing running any more
  const points = page.locator('[data-testid="placement"] .scatterlayer .trace:nth-of-type(2) .points path');
  await page.waitForFunction(() => document.querySelectorAll('[data-testid="placement"] .scatterlayer .trace:nth-of-type(2) .points path').length === 6);
  assert.equal(await points.count(), 6);
  await page.getByTestId("cylinder").waitFor();
  await shot("live-scan");
});

await step("images by angle: one shared exposure, a viewer scrubbed by slider or by the plot, a lightbox with arrow keys", async () => {
  await page.goto(jobUrl);
  const shown = page.getByTestId("exposure-shown");
  await shown.filter({ hasText: "its own white point" }).waitFor();
  await page.getByTestId("exposure-mode").selectOption("scan");
  await shown.filter({ hasText: /one white point \(\d/ }).waitFor();
  await page.waitForFunction(() => [...document.querySelectorAll(".thumbs img")].every((i) => i.src.includes("white=scan")));
  const caption = page.getByTestId("viewer-caption");
  const first = await caption.textContent();
  assert.match(first, /^sample \d+: t = -30° .*mean luminance/); // angle order starts at the path's start
  await page.getByTestId("viewer-slider").focus();
  await page.keyboard.press("ArrowRight");
  await caption.filter({ hasNotText: first }).waitFor();
  const tOf = (text) => Number(text.match(/t = (-?[\d.]+)°/)[1]);
  assert.ok(tOf(await caption.textContent()) > -30); // the next angle along the path, whatever order it was taken in
  // a click on the placement plot shows that sample
  const point = page.locator('[data-testid="placement"] .scatterlayer .trace:nth-of-type(2) .points path').last();
  await point.scrollIntoViewIfNeeded();
  const box = await point.boundingBox(); // plotly takes clicks on its drag layer above the points
  await page.mouse.move(box.x + box.width / 2, box.y + box.height / 2);
  await page.locator('[data-testid="placement"] .hoverlayer .hovertext').waitFor(); // plotly found the point
  await page.mouse.click(box.x + box.width / 2, box.y + box.height / 2);
  const order = (await page.evaluate(() => document.querySelector('[data-testid="placement"]').data[1].customdata.at(-1)));
  await caption.filter({ hasText: `sample ${order}:` }).waitFor();
  // thumbnails: alt text is the caption; a click opens the lightbox, arrows move, Escape closes
  const thumb = page.locator(".thumbs figure").first();
  assert.equal(await thumb.locator("img").getAttribute("alt"), (await thumb.locator("figcaption").textContent()).replace(/\s*EXR\s*$/, "").trim());
  await thumb.locator("button.thumb").click();
  const boxed = page.getByTestId("lightbox-viewer-caption");
  await boxed.waitFor();
  const before = await boxed.textContent();
  await page.keyboard.press("ArrowRight");
  await boxed.filter({ hasNotText: before }).waitFor();
  await shot("lightbox");
  await page.keyboard.press("Escape");
  await page.waitForFunction(() => !document.querySelector('[data-testid="lightbox"]').open);
  await page.getByTestId("exposure-mode").selectOption("own");
});

await step("open it in the archive and download the cylinder PNG", async () => {
  await page.goto(`${base}/#/archive`);
  await page.getByTestId("search").fill("green"); // applies as typed
  await page.getByTestId("total").filter({ hasText: "1 scan(s)" }).waitFor(); // the resin scan, not the steel one
  await page.waitForFunction(() => location.hash === "#/archive?q=green"); // the filter is in the address
  await page.reload();
  assert.equal(await page.getByTestId("search").inputValue(), "green");
  await page.getByTestId("total").filter({ hasText: "1 scan(s)" }).waitFor();
  await page.getByTestId("search").fill("");
  await page.getByTestId("filter-material").fill("RESIN"); // part of the name, any case
  await page.getByTestId("total").filter({ hasText: "1 scan(s)" }).waitFor();
  await page.getByTestId("filter-since").fill("2026-02-01");
  await page.getByTestId("filter-until").fill("2026-01-01");
  await page.getByTestId("dates-backwards").waitFor();
  await page.getByTestId("filter-until").fill("");
  await page.getByTestId("filter-since").fill("");
  await page.getByTestId("filter-material").fill("no-such-material");
  await page.getByTestId("empty").filter({ hasText: "No scan matches these filters." }).waitFor();
  await page.getByRole("button", { name: "Clear filters" }).click();
  await page.getByTestId("sort-material").click();
  await page.waitForFunction(() => document.querySelector('th[aria-sort="descending"] [data-testid="sort-material"]'));
  await page.getByTestId("filter-material").fill("green");
  await page.getByTestId("total").filter({ hasText: "1 scan(s)" }).waitFor();
  await page.getByTestId("filter-rig").fill("SI"); // part of the rig's name, any case
  await page.getByTestId("total").filter({ hasText: "1 scan(s)" }).waitFor();
  await page.getByTestId("filter-rig").fill("tour");
  await page.getByTestId("empty").waitFor();
  await page.getByTestId("filter-rig").fill("");
  await page.getByTestId("total").filter({ hasText: "1 scan(s)" }).waitFor();
  await shot("archive");
  await page.getByTestId("scans").locator("tbody tr").first().locator("td").nth(1).click(); // the row, not its link
  await page.getByTestId("job-state").filter({ hasText: "completed" }).waitFor();
  await page.getByTestId("edit").click();
  await page.getByTestId("edit-notes").fill("lit from the left; batch 7");
  await page.getByTestId("edit-tags").fill("batch-7, resin");
  await page.getByTestId("save-edit").click();
  await page.getByTestId("scan-notes").filter({ hasText: "lit from the left; batch 7" }).waitFor();
  await page.getByTestId("scan-status-line").filter({ hasText: "Tags batch-7, resin" }).waitFor();
  const [download] = await Promise.all([page.waitForEvent("download"), page.getByTestId("download-cylinder-png").click()]);
  const file = join(work, "cylinder.png");
  await download.saveAs(file);
  const { width, height } = pngSize(readFileSync(file));
  assert.equal(width, 512);
  assert.equal(height, 64);
  await shot("scan");
});

await step("a dense scan imported into the archive shows the strategy comparison (Figure 6)", async () => {
  const dense = join(work, "dense");
  execFileSync(btfscan, ["simulate", "stainless-sus2b", dense, "--size", "16", "--start", "-30", "--stop", "30",
    "--resolution", "2", "--light-offset", "-10"]);
  const python = join(root, ".venv", "bin", "python");
  execFileSync(python, ["-c", "import shutil, sys; shutil.make_archive(sys.argv[1], 'zip', sys.argv[2])", join(work, "dense"), dense]);
  const form = new FormData();
  form.append("file", new Blob([readFileSync(join(work, "dense.zip"))]), "dense.zip");
  const r = await fetch(`${base}/api/scans/import`, { method: "POST", body: form, headers: { Authorization: `Bearer ${keys.operator}` } });
  const text = await r.text();
  assert.equal(r.status, 201, text);
  await page.goto(`${base}/#/scan/${JSON.parse(text).id}`);
  await page.getByRole("button", { name: "evaluate the strategies" }).click();
  await page.waitForFunction(() => document.querySelectorAll('[data-testid="comparison"] .scatterlayer .trace').length === 3, null, { timeout: 120000 });
  await shot("dense-scan-comparison");
});

await step("an emergency stop pauses the job with its message; after a reset and Resume the message is gone", async () => {
  // 2,000 samples of ubo81 x ubo81 on the rig at a fiftieth of real motion: minutes, however long the sphere
  // below takes to render (at time scale 0 the job could end first on a loaded machine); cancelled after
  const auth = { Authorization: `Bearer ${keys.operator}` };
  const r = await page.request.post(`${base}/api/jobs`, { data: { rig: "watch", material: "random:8", n: 2000, strategy: "uniform", plan: { kind: "hemisphere", lights: "ubo81", views: "ubo81" } }, headers: auth });
  assert.equal(r.status(), 201, await r.text());
  const job = await r.json();
  try {
    // a sphere of five samples or more takes the server seconds to render: the page leaves while it renders
    const rendering = page.waitForRequest((q) => q.url().includes("/sphere.png") && Number(new URL(q.url()).searchParams.get("n")) >= 5, { timeout: 60000 });
    await page.goto(`${base}/#/job/${job.id}`);
    await page.getByTestId("job-state").filter({ hasText: "running" }).waitFor();
    const sphere = await rendering;
    const ended = new Promise((done) => {
      page.on("requestfinished", (q) => q === sphere && done("finished"));
      page.on("requestfailed", (q) => q === sphere && done(q.failure()?.errorText));
    });
    await page.goto(`${base}/#/`);
    // the browser would finish a removed image's request, and the server render it for no one (holding one of
    // its two sphere renders: the next page's preview refused); the page takes the source away, the request ends
    assert.equal(await ended, "net::ERR_ABORTED", `${sphere.url()}: left running after the page was left`);
    const before = await (await page.request.get(`${base}/api/jobs/${job.id}`, { headers: auth })).json();
    assert.equal(before.state, "running", `job ${job.id} before the emergency stop: ${JSON.stringify(before)}`);
    await page.getByTestId("rig-watch").getByTestId("estop").click();
    await page.getByTestId("rig-watch").getByTestId("rig-state").filter({ hasText: "stopped" }).waitFor();
    await page.getByTestId("rig-watch").getByTestId("resume-blocked").filter({ hasText: "reset or home it first" }).waitFor();
    await page.goto(`${base}/#/job/${job.id}`);
    await page.getByTestId("job-error").filter({ hasText: "emergency stop by operator-key; reset the rig, then resume the job" }).waitFor();
    await page.getByTestId("resume-blocked").waitFor();
    assert.equal(await page.getByRole("button", { name: "Resume" }).isDisabled(), true); // and the reason is in text
    await shot("emergency-stop");
    await page.goto(`${base}/#/`);
    await page.getByRole("button", { name: "Reset" }).click();
    await page.getByTestId("rig-watch").getByTestId("rig-state").filter({ hasText: "paused" }).waitFor();
    await page.goto(`${base}/#/job/${job.id}`);
    await page.getByTestId("notice").filter({ hasText: "emergency stop" }).waitFor(); // the stop's notice ...
    await page.getByRole("button", { name: "Resume" }).click();
    await page.getByTestId("job-state").filter({ hasText: "running" }).waitFor();
    assert.equal(await page.getByTestId("job-error").count(), 0); // the stop's message is history now
    await page.getByTestId("notice").filter({ hasText: "emergency stop" }).waitFor({ state: "detached" }); // ... too
    await page.getByRole("button", { name: "Cancel" }).click(); // asks first (accepted here)
    await page.getByTestId("job-state").filter({ hasText: "cancelled" }).waitFor({ timeout: 60000 });
    assert.equal(await page.getByTestId("job-error").count(), 0);
    const scanId = (await (await page.request.get(`${base}/api/jobs/${job.id}`, { headers: auth })).json()).scan_id;
    // the scan closes too, whether its worker was at a sample boundary or had not taken the job up again yet
    const scanOf = async () => (await page.request.get(`${base}/api/scans/${scanId}`, { headers: auth })).json();
    await until(scanOf, (scan) => scan.status === "cancelled", `scan ${scanId} cancelled after its job`, 30000, 100);
    await page.getByTestId("job-log").locator("summary").click();
    await page.getByTestId("job-log").filter({ hasText: "paused: emergency stop by operator-key" }).waitFor();
    await page.getByTestId("job-log").filter({ hasText: `job ${job.id} running by operator-key` }).waitFor();
  } finally { // failed or not, the rig is left free for the steps after this one
    await page.request.post(`${base}/api/jobs/${job.id}/cancel`, { headers: auth });
    await page.request.post(`${base}/api/rigs/watch/reset`, { headers: auth });
  }
});

await step("two scans of one material compared: placements overlaid, cylinders side by side, scores against a dense scan", async () => {
  const dense = join(work, "dense64");
  execFileSync(btfscan, ["simulate", "black-velvet", dense, "--size", "64", "--start", "-30", "--stop", "30",
    "--resolution", "2", "--light-offset", "-10"]);
  execFileSync(join(root, ".venv", "bin", "python"), ["-c", "import shutil, sys; shutil.make_archive(sys.argv[1], 'zip', sys.argv[2])", dense, dense]);
  const auth = { Authorization: `Bearer ${keys.operator}` };
  const imported = await page.request.post(`${base}/api/scans/import`, {
    multipart: { file: { name: "dense64.zip", mimeType: "application/zip", buffer: readFileSync(`${dense}.zip`) } }, headers: auth,
  });
  assert.equal(imported.status(), 201, await imported.text());
  const ref = (await imported.json()).id;
  const scans = [];
  for (const strategy of ["uniform", "adaptive"]) {
    const r = await page.request.post(`${base}/api/jobs`, { data: { rig: "sim", material: "black-velvet", n: 6, strategy, plan: { start: -30, stop: 30, resolution: 2 } }, headers: auth });
    const id = (await r.json()).id;
    const read = async () => (await page.request.get(`${base}/api/jobs/${id}`, { headers: auth })).json();
    scans.push((await until(read, (job) => job.state === "completed", `job ${id} completed`)).scan_id);
  }
  await page.goto(`${base}/#/archive?material=black-velvet`);
  for (const id of scans) await page.getByTestId(`pick-${id}`).check();
  await page.getByTestId("compare-link").click();
  await page.waitForURL(new RegExp(`#/compare\\?a=${scans[0]}&b=${scans[1]}`));
  const scored = [];
  const count = (q) => q.url().includes("/score?") && scored.push(q.url());
  page.on("request", count);
  await page.getByTestId("compare-ref").pressSequentially(String(ref)); // typed, a key at a time
  await page.keyboard.press("Enter");
  await page.getByTestId("compare-scores").waitFor({ timeout: 60000 });
  page.off("request", count);
  assert.equal(scored.length, 2, scored.join("\n")); // one comparison: one score of each scan (they were 6)
  compareUrl = page.url();
  for (const id of ["score-a", "score-b"]) {
    const v = Number(await page.getByTestId(id).textContent());
    assert.ok(v > 0 && v <= 1, `${id}: ${v}`);
  }
  await page.waitForFunction(() => document.querySelectorAll('[data-testid="compare-placement"] .scatterlayer .trace').length === 2);
  await shot("compare");
});

await step("submit a hemisphere scan through the form and watch both polar plots and the sphere fill in", async () => {
  await page.goto(`${base}/#/new`);
  await page.getByTestId("material-mode").selectOption("random"); // a family material
  await page.getByTestId("material-seed").fill("3");
  await page.getByTestId("plan-kind").selectOption("hemisphere");
  for (const which of ["light", "view"]) {
    await page.getByTestId(`${which}-set`).selectOption("rings");
    await page.getByTestId(`${which}-step`).fill("30");
    await page.getByTestId(`${which}-top`).fill("60");
  }
  await page.getByTestId("n").fill("20");
  await page.getByTestId("reachable").filter({ hasText: "reaches 272 of the pairs; 17 are left out" }).waitFor();
  await page.getByTestId("estimate").waitFor();
  await shot("new-hemisphere-scan");
  await page.getByTestId("submit").click();
  await page.waitForURL(/#\/job\/\d+/);
  hemisphereUrl = page.url();
  await page.getByTestId("job-state").filter({ hasText: "completed" }).waitFor({ timeout: 60000 });
  await page.getByTestId("job-done").filter({ hasText: "20 / 20 samples (100 %)" }).waitFor();
  for (const plot of ["polar-lights", "polar-views"]) {
    await page.waitForFunction((id) => document.querySelectorAll(`[data-testid="${id}"] .scatterlayer .trace:last-of-type .points path`).length === 20, plot);
    // 17 pairs the rig cannot reach, each light's light = view pair: no direction is unreachable (none is
    // marked x, where ubo81 x ubo81 marked all 81), and each says on hover that one of its 17 pairs is left out
    await page.waitForFunction((id) => document.querySelector(`[data-testid="${id}"]`).data?.[0].text.some((t) => t.includes("pairs out of")), plot);
    const traces = await page.evaluate((id) => document.querySelector(`[data-testid="${id}"]`).data.map((t) => ({ name: t.name, x: t.x.length, text: t.text })), plot);
    assert.deepEqual(traces.map((t) => [t.name, t.x]), [["planned", 17], ["unreachable", 0], ["samples", 20]]);
    assert.ok(traces[0].text.every((t) => t.endsWith("(1 of its 17 pairs out of the rig's reach)")), traces[0].text.join("; "));
  }
  await page.getByRole("heading", { name: /17 pairs out of the rig's reach, on hover/ }).waitFor();
  await page.waitForFunction(() => document.querySelector('[data-testid="sphere"]')?.naturalWidth === 256);
  // the sphere as a file, for the light chosen
  await page.getByTestId("sphere-light").selectOption("70,0");
  const [sphere] = await Promise.all([page.waitForEvent("download"), page.getByTestId("download-sphere-png").click()]);
  assert.match(sphere.suggestedFilename(), /^scan\d{6}-sphere-70-0\.png$/);
  await sphere.saveAs(join(work, "sphere.png"));
  assert.deepEqual(pngSize(readFileSync(join(work, "sphere.png"))), { width: 512, height: 512 });
  await page.getByTestId("sphere-light").selectOption("45,0");
  // the direction picker: a typed direction finds the nearest measured sample and shows it
  // through the browser's context, not node's fetch: a pooled keep-alive socket left here would be reused by
  // the next step's upload seconds later, just as the server closes it
  const samples = await (await page.request.get(`${base}/api/scans/${await scanIdOf(page)}/samples`, { headers: { Authorization: `Bearer ${keys.operator}` } })).json();
  const target = samples[7];
  for (const [id, value] of [["pick-theta-l", target.theta_l], ["pick-phi-l", target.phi_l], ["pick-theta-v", target.theta_v], ["pick-phi-v", target.phi_v]]) {
    await page.getByTestId(id).fill(String(value));
  }
  await page.getByTestId("picked").filter({ hasText: `sample 8: light ${target.theta_l}°/${target.phi_l}°, view ${target.theta_v}°/${target.phi_v}° (0.0° away)` }).waitFor();
  await page.waitForFunction(() => document.querySelector('[data-testid="picked-image"]')?.naturalWidth > 0);
  await shot("live-hemisphere-scan");
  // exported in the Bonn layout from the page, and imported back: the same 20 pairs
  const [download] = await Promise.all([page.waitForEvent("download"), page.getByTestId("download-ubo").click()]);
  const bonn = join(work, "exported-ubo.zip");
  await download.saveAs(bonn);
  // the same in half floats, offered beside it: a third of the size (a 328-sample export was 914 MB)
  const [half] = await Promise.all([page.waitForEvent("download"), page.getByTestId("download-ubo-half").click()]);
  const halfZip = join(work, "exported-ubo-half.zip");
  await half.saveAs(halfZip);
  assert.ok(statSync(halfZip).size < 0.7 * statSync(bonn).size, `half ${statSync(halfZip).size} B, full ${statSync(bonn).size} B`);
  const back = await page.request.post(`${base}/api/scans/import`, {
    multipart: { file: { name: "exported-ubo.zip", mimeType: "application/zip", buffer: readFileSync(bonn) } },
    headers: { Authorization: `Bearer ${keys.operator}` },
  });
  assert.equal(back.status(), 201, await back.text());
  const imported = await back.json();
  assert.equal(imported.n, 20);
  const pairs = (list) => list.map((s) => `${s.theta_l} ${s.phi_l} ${s.theta_v} ${s.phi_v}`).sort();
  const again = await (await page.request.get(`${base}/api/scans/${imported.id}/samples`, { headers: { Authorization: `Bearer ${keys.operator}` } })).json();
  assert.deepEqual(pairs(again), pairs(samples));
});

await step("a hemisphere scan with a quality target stops at the batch whose estimate reaches it, its page says so, and it is reconstructed whole", async () => {
  await page.goto(`${base}/#/new`);
  await page.getByTestId("material-mode").selectOption("random");
  await page.getByTestId("material-seed").fill("5");
  await page.getByTestId("plan-kind").selectOption("hemisphere");
  for (const which of ["light", "view"]) {
    await page.getByTestId(`${which}-set`).selectOption("rings");
    await page.getByTestId(`${which}-step`).fill("30");
    await page.getByTestId(`${which}-top`).fill("60");
  }
  await page.getByTestId("n").fill("80");
  await page.getByTestId("until-on").check();
  await page.getByTestId("until").fill("1.5");
  await page.getByTestId("error-until").filter({ hasText: /sphere score above 0, at most 1/i }).waitFor(); // the form's own check
  assert.equal(await page.getByTestId("submit").isDisabled(), true);
  await page.getByTestId("until").fill("0.05"); // any estimate reaches it: the first one stops the scan
  await page.getByTestId("submit").click();
  await page.waitForURL(/#\/job\/\d+/);
  await page.getByTestId("job-state").filter({ hasText: "completed" }).waitFor({ timeout: 60000 });
  await page.getByTestId("quality").filter({ hasText: /Stops at an estimated sphere score of 0\.05: [01]\.\d{3} after 31 samples \((interpolation|prior)\), reached/ }).waitFor();
  const scan = await (await page.request.get(`${base}/api/scans/${await scanIdOf(page)}`, { headers: { Authorization: `Bearer ${keys.operator}` } })).json();
  assert.equal(scan.samples, 32); // the batch in flight is finished, nothing more is measured
  assert.equal(scan.until, 0.05);
  assert.equal(scan.estimates.length, 1);
  // the whole BTF from its 32 samples, made on the server and offered for download
  await page.getByTestId("reconstruct").click();
  await page.getByTestId("reconstruction").filter({ hasText: /289 pairs from 32 samples, made by (interpolation|prior) \(auto\)/ }).waitFor({ timeout: 60000 });
  const [whole] = await Promise.all([page.waitForEvent("download"), page.getByTestId("download-reconstruction").click()]);
  assert.match(whole.suggestedFilename(), /^scan\d{6}-reconstructed\.zip$/);
});

await step("a hemisphere scan is paused and resumed from its page", async () => {
  // every one of the 272 reachable pairs: seconds of work even at time scale 0, so the pause lands well before
  // the end
  const rings = { theta_step: 30, theta_max: 60 };
  const body = { rig: "sim", material: "velvet", n: 272, strategy: "adaptive", plan: { kind: "hemisphere", lights: rings, views: rings } };
  const r = await page.request.post(`${base}/api/jobs`, { data: body, headers: { Authorization: `Bearer ${keys.operator}` } });
  assert.equal(r.status(), 201, await r.text());
  const job = await r.json();
  await page.goto(`${base}/#/job/${job.id}`);
  await page.waitForFunction(() => /^\d+ % sim - btfscan$/.test(document.title)); // the tab shows the progress
  // one count and one state on the page, whenever it is looked at: the progress, the viewer's "i / n", the
  // thumbnails and the newest sample's number are the same number (they were 26, 25 and 24 at once)
  const counts = () => page.evaluate(() => {
    const main = document.querySelector("main");
    const viewer = main.querySelector('[data-testid="viewer"] .row .muted')?.textContent ?? "";
    return {
      progress: Number(main.querySelector('[data-testid="job-done"]').textContent.match(/^(\d+) \/ 272 samples/)?.[1]),
      bar: Number(main.querySelector('[data-testid="job-progress"]').value),
      viewer: viewer ? Number(viewer.split(" / ")[1]) : 0,
      thumbs: main.querySelectorAll(".thumbs figure").length,
      newest: Number([...main.querySelectorAll("h2.h3")].map((h) => h.textContent.match(/^Newest sample \((\d+):/)?.[1]).find(Boolean) ?? 0),
      states: [...main.querySelectorAll(".state")].map((e) => e.textContent),
      said: (main.textContent.match(/\d+ (of|\/) (n = )?\d+ samples/g) ?? []).length,
    };
  });
  await page.getByTestId("viewer").waitFor();
  for (let i = 0; i < 8; i++) {
    const c = await counts();
    assert.ok(c.progress > 0, JSON.stringify(c));
    assert.deepEqual([c.bar, c.viewer, c.thumbs, c.newest], [c.progress, c.progress, c.progress, c.progress], JSON.stringify(c));
    assert.deepEqual(c.states, ["running"], JSON.stringify(c)); // the state once, in the heading
    assert.equal(c.said, 1, JSON.stringify(c)); // the count once
    await new Promise((w) => setTimeout(w, 150));
  }
  const scanId = await scanIdOf(page);
  await page.getByRole("button", { name: "Pause" }).click();
  await page.getByRole("button", { name: "Resume" }).waitFor({ timeout: 30000 }); // the pause answered
  // from its answer on, the truth everywhere: the job paused with as many samples as its scan, the scan paused
  const auth = { headers: { Authorization: `Bearer ${keys.operator}` } };
  const paused = await (await page.request.get(`${base}/api/jobs/${job.id}`, auth)).json();
  const scan = await (await page.request.get(`${base}/api/scans/${scanId}`, auth)).json();
  assert.ok(paused.done < 272, `paused after ${paused.done} of 272`);
  assert.deepEqual([paused.state, paused.pausing, scan.status, scan.samples], ["paused", false, "paused", paused.done]);
  await page.getByTestId("job-state").filter({ hasText: "paused" }).waitFor();
  await page.getByTestId("job-done").filter({ hasText: `${paused.done} / 272 samples` }).waitFor();
  await shot("hemisphere-scan-paused");
  await page.goto(`${base}/#/archive`);
  const row = page.getByTestId("scans").locator("tbody tr", { hasText: `${scanId} (job ${job.id})` });
  await row.waitFor();
  assert.equal(await row.locator("td.state").textContent(), "paused"); // said at once, not "running" for seconds
  // the rigs view and the wall name the job alike: by its scan, then its job
  await page.goto(`${base}/#/`);
  await page.getByTestId("rig-sim").getByTestId("rig-job").filter({ hasText: `Scan ${scanId} (job ${job.id}): velvet paused` }).waitFor();
  await page.goto(`${base}/#/wall`);
  await page.getByTestId("wall-sim").getByTestId("wall-job").filter({ hasText: `scan ${scanId} (job ${job.id}) · velvet paused` }).waitFor();
  await page.goto(`${base}/#/job/${job.id}`);
  await page.getByRole("button", { name: "Resume" }).click();
  await page.getByTestId("job-state").filter({ hasText: "completed" }).waitFor({ timeout: 180000 });
  await page.getByTestId("job-done").filter({ hasText: "272 / 272 samples (100 %)" }).waitFor();
});

await step("a Bonn database zip imported into the archive shows its sphere and the strategy comparison", async () => {
  const dense = join(work, "hemisphere");
  execFileSync(btfscan, ["simulate", "random:5", dense, "--plan", "rings:30,60", "--size", "16"]);
  execFileSync(btfscan, ["export", dense, join(work, "bonn.zip"), "--format", "ubo2003", "--images", "jpeg"]);
  await page.goto(`${base}/#/archive`); // imported from the archive view, its upload's progress shown
  await page.getByTestId("import-file").setInputFiles(join(work, "bonn.zip"));
  await page.getByTestId("import").click();
  await page.waitForURL(/#\/scan\/\d+$/, { timeout: 60000 });
  const sphere = page.getByTestId("sphere");
  await sphere.waitFor();
  await page.waitForFunction(() => document.querySelector('[data-testid="sphere"]')?.naturalWidth === 256);
  await page.getByTestId("sphere-light").selectOption("70,0");
  await page.waitForFunction(() => document.querySelector('[data-testid="sphere"]')?.getAttribute("src")?.includes("light=70%2C0"));
  await page.getByRole("button", { name: "evaluate the strategies" }).click();
  await page.waitForFunction(() => document.querySelectorAll('[data-testid="comparison"] .scatterlayer .trace').length === 3, null, { timeout: 120000 });
  assert.equal(await page.getByText("sphere score (SSIM of the renders)").count(), 1);
  await shot("hemisphere-scan-sphere-and-comparison");
});

await step("a camera-mode rig calibrates itself at its first scan; the rigs view, the scan page and its images say how", async () => {
  await page.goto(`${base}/#/`);
  await page.getByTestId("rig-vision").getByTestId("calibration").filter({ hasText: "calibrates itself at its first scan" }).waitFor();
  const body = { rig: "vision", material: "random:31", n: 3, strategy: "uniform", plan: { start: -20, stop: 20, resolution: 2 } };
  const r = await page.request.post(`${base}/api/jobs`, { data: body, headers: { Authorization: `Bearer ${keys.operator}` } });
  assert.equal(r.status(), 201, await r.text());
  const job = await r.json();
  await page.getByTestId("rig-vision").getByTestId("calibration").filter({ hasText: /^Camera calibrated \d{4}-\d\d-\d\d \d\d:\d\d by worker \(first use\): lens 0\.\d+ px rms, rig 0\.\d+ px rms, colour 0\.\d+ rms\.$/ })
    .waitFor({ timeout: 120000 });
  await page.goto(`${base}/#/job/${job.id}`);
  await page.getByTestId("job-state").filter({ hasText: "completed" }).waitFor({ timeout: 60000 });
  await page.getByTestId("processing").filter({ hasText: /^Camera mode: images rectified to 64 × 64\s+texels, in reflectance factor[\s\S]*with the calibration calibration\/vision\/\d{8}T/ }).waitFor();
  await page.getByTestId("viewer-caption").filter({ hasText: /placed by \d+ markers, 0\.\d\d texels rms$/ }).waitFor();
  await shot("camera-mode-scan");
});

await step("the form says what is wrong next to the field, in words, and the server's reason clears when fixed", async () => {
  await fillScan(500);
  await page.getByTestId("error-n").filter({ hasText: "a whole number between 1 and 31 (the points of this plan)" }).waitFor();
  assert.equal(await page.getByTestId("submit").isDisabled(), true); // the form knows: no round trip to refuse it
  await page.getByTestId("n").fill("12");
  assert.equal(await page.getByTestId("error-n").count(), 0);
  expected = /status of 422/; // the browser logs the refused estimate
  await page.getByTestId("offset").fill("-3"); // only the server's kinematics know this one
  // at the light offset, whose fault it is (it was said under Plan)
  await page.getByTestId("error-plan.light_offset").filter({ hasText: "must stay 5 deg from the camera" }).waitFor();
  assert.equal(await page.getByTestId("error-plan").count(), 0);
  const text = await page.getByTestId("error-plan.light_offset").textContent();
  assert.ok(!/plan[.:]|\{'/.test(text), `the reason shows an API path or a Python literal: ${text}`);
  await shot("invalid-scan");
  await page.getByTestId("offset").fill("-10");
  await page.getByTestId("estimate").waitFor();
  assert.equal(await page.getByTestId("error-plan.light_offset").count(), 0);
  await page.getByTestId("offset").fill("-70"); // the light below the horizon (at t = -30: -100): the form's own check, there too
  await page.getByTestId("error-plan.light_offset").filter({ hasText: "puts the light below the horizon at the path's start" }).waitFor();
  await page.getByTestId("offset").fill("-10");
  // pasted pairs: comments before the header are fine; an unreachable pair is named by the line it is on
  await page.getByTestId("plan-kind").selectOption("directions");
  const pairs = "# from the rig PC, 2026-12-18\n\ntheta_l,phi_l,theta_v,phi_v\n30,0,10,0\n40,0,20,0\n";
  await page.getByTestId("directions").fill(pairs);
  await page.getByTestId("n").fill("2");
  await page.getByTestId("estimate").waitFor();
  assert.equal(await page.getByTestId("error-plan.directions").count(), 0);
  await page.getByTestId("directions").fill(`${pairs}30,0,30,0\n`); // light = view: the light arm would hide the camera
  await page.getByTestId("error-plan.directions").filter({ hasText: "line 6: pair 3 (light theta 30, phi 0; view theta 30, phi 0) is unreachable on rig sim" }).waitFor();
  assert.ok(!/t = /.test(await page.getByTestId("error-plan.directions").textContent()), "named as a path's t");
  await page.getByTestId("plan-kind").selectOption("in-plane");
  expected = null;
});

await step("an unknown page, job or scan says so and shows the way back", async () => {
  for (const [hash, what] of [["#/scan/999", "There is no scan 999."], ["#/job/999", "There is no job 999."], ["#/nowhere", "There is no page #/nowhere."]]) {
    expected = /status of 404/;
    await page.goto(`${base}/${hash}`);
    await page.getByTestId("not-found").filter({ hasText: what }).waitFor();
    assert.equal(await page.getByTestId("not-found").getByRole("link", { name: /Back to/ }).count(), 1);
  }
  expected = null;
  await shot("not-found");
});

await step("the rigs view shows the rig, its position and the emergency stop", async () => {
  await page.goto(`${base}/#/`);
  await page.getByTestId("rig-sim").waitFor();
  await page.getByTestId("rig-sim").getByTestId("rig-state").filter({ hasText: "idle" }).waitFor();
  await page.getByTestId("rig-sim").getByTestId("position").waitFor();
  await page.getByTestId("connection").filter({ hasText: "connected" }).waitFor();
  await shot("rigs");
  await page.goto(`${base}/#/wall`); // every rig at a glance
  await page.getByTestId("wall-sim").filter({ hasText: /scan \d+/ }).waitFor();
  await page.goto(`${base}/#/wall?kiosk`);
  await page.getByTestId("wall-sim").waitFor();
  assert.equal(await page.locator("nav").count(), 0); // a wall screen: no navigation, no controls
  assert.equal(await page.locator("main button, main a").count(), 0);
  await shot("wall-kiosk");
  await page.setViewportSize({ width: 1024, height: 768 });
  await shot("rigs-laptop");
  await page.goto(jobUrl);
  await page.locator('[data-testid="placement"] .main-svg').first().waitFor();
  const background = () => page.evaluate(() => getComputedStyle(document.querySelector('[data-testid="placement"] .main-svg')).backgroundColor);
  assert.equal(await background(), "rgb(255, 255, 255)");
  await page.emulateMedia({ colorScheme: "dark" }); // switched while the page is open: the plot follows
  await page.waitForFunction(() => getComputedStyle(document.querySelector('[data-testid="placement"] .main-svg')).backgroundColor === "rgb(29, 32, 36)");
  await shot("live-scan-dark");
  await page.emulateMedia({ colorScheme: "light" });
  await page.setViewportSize({ width: 1280, height: 900 });
});

await step("the page reconnects after the server restarts and catches up with what it missed", async () => {
  await page.goto(`${base}/#/`);
  await page.getByTestId("connection").filter({ hasText: "connected" }).waitFor();
  expected = /ERR_CONNECTION_REFUSED|WebSocket|Failed to load resource/; // the browser logs the refused reconnections
  await stopServer(server);
  await page.getByTestId("connection").filter({ hasText: /^reconnecting since \d/ }).waitFor();
  await page.getByTestId("stale").filter({ hasText: "may be out of date" }).waitFor(); // what is shown is marked
  await shot("server-down");
  server = await launch();
  const r = await fetch(`${base}/api/jobs`, {
    method: "POST",
    headers: { Authorization: `Bearer ${keys.operator}`, "Content-Type": "application/json" },
    body: JSON.stringify({ rig: "sim", material: "after-restart", n: 3, plan: { start: -30, stop: 30, resolution: 2 } }),
  });
  const text = await r.text();
  assert.equal(r.status, 201, text);
  const job = JSON.parse(text);
  await page.getByTestId("connection").filter({ hasText: "connected" }).waitFor({ timeout: 30000 });
  assert.equal(await page.getByTestId("stale").count(), 0);
  await page.goto(`${base}/#/job/${job.id}`); // the events it missed while away arrive as it reconnects
  try {
    await page.getByTestId("job-state").filter({ hasText: "completed" }).waitFor({ timeout: 30000 });
  } catch (e) {
    const now = await (await fetch(`${base}/api/jobs/${job.id}`, { headers: { Authorization: `Bearer ${keys.operator}` } })).json();
    throw new Error(`job ${job.id} is ${JSON.stringify(now)}: ${e.message}`);
  }
  expected = null;
});

await step("a viewer key cannot submit, and the form says why", async () => {
  await useKey(keys.viewer);
  await page.getByTestId("role").filter({ hasText: "role viewer" }).waitFor();
  await page.goto(`${base}/#/new`);
  const submit = page.getByTestId("submit");
  await submit.waitFor();
  assert.equal(await submit.isDisabled(), true);
  await page.getByTestId("submit-denied").filter({ hasText: "viewer key cannot do this: it needs an operator key" }).waitFor();
  await page.goto(`${base}/#/`);
  assert.equal(await page.getByTestId("rig-sim").getByTestId("estop").isDisabled(), true);
  await shot("viewer");
});

await step("an admin lists, creates (shown once) and revokes keys in the Keys view", async () => {
  await useKey(keys.admin);
  await page.getByTestId("role").filter({ hasText: "role admin" }).waitFor();
  await page.getByTestId("key-list").waitFor();
  await page.getByTestId("new-key-name").fill("rig-pc-2");
  await page.getByTestId("new-key-role").selectOption("viewer");
  await page.getByTestId("create-key").click();
  const made = (await page.getByTestId("made-key-value").textContent()).trim();
  const me = async () => (await page.request.get(`${base}/api/me`, { headers: { Authorization: `Bearer ${made}` } }));
  assert.equal((await (await me()).json()).role, "viewer");
  const row = page.getByTestId("key-list").locator("tr", { hasText: "rig-pc-2" });
  await shot("keys-admin");
  await row.getByRole("button", { name: "revoke rig-pc-2" }).click();
  await row.getByRole("button").waitFor({ state: "detached" });
  assert.equal((await me()).status(), 401);
  await useKey(keys.operator);
  await page.getByTestId("role").filter({ hasText: "role operator" }).waitFor();
  assert.equal(await page.getByTestId("key-admin").count(), 0); // an operator does not manage keys
});

await step("a refused key is said once, and the page reads without it where the server allows", async () => {
  expected = /status of 40[14]/; // the refused key; Chromium asks a bare file's origin for /favicon.ico
  await page.goto(`${base}/favicon.svg`); // the origin without the app running (it would act on the key at once)
  await page.evaluate(() => localStorage.setItem("btfscan-key", "btf_not_a_key"));
  await page.goto(`${base}/#/`);
  await page.getByTestId("key-refused").filter({ hasText: "You are reading without a key" }).waitFor();
  await page.getByTestId("rig-sim").waitFor(); // anonymous reading is open on this server
  await page.getByTestId("connection").filter({ hasText: "connected" }).waitFor();
  assert.equal(await page.getByText("The server refused the key").count(), 1);
  assert.equal(await page.getByTestId("error").count(), 0); // no second copy in the view
  assert.equal(await page.getByTestId("who").textContent(), "key refused");
  assert.equal(await page.evaluate(() => localStorage.getItem("btfscan-key")), null);
  await shot("key-refused");
  expected = null;
});

await step("a key revoked while its page is open turns the form off at once (printed: how soon), the refusal said once", async () => {
  expected = /status of 401/; // the revoked key's last requests
  const admin = { Authorization: `Bearer ${keys.admin}` };
  const made = await (await page.request.post(`${base}/api/keys`, { data: { name: "bench-pc", role: "operator" }, headers: admin })).json();
  await useKey(made.key);
  await page.getByTestId("role").filter({ hasText: "role operator" }).waitFor();
  await fillScan(6);
  await page.getByTestId("estimate").waitFor();
  assert.equal(await page.getByTestId("submit").isDisabled(), false);
  await page.getByTestId("connection").filter({ hasText: "connected" }).waitFor();
  const revoked = Date.now();
  assert.equal((await page.request.delete(`${base}/api/keys/${made.id}`, { headers: admin })).status(), 200);
  await page.waitForFunction(() => document.querySelector('[data-testid="submit"]').disabled, null, { timeout: 10000 });
  console.log(`     the form turned off ${Date.now() - revoked} ms after the key was revoked, nothing clicked`);
  await page.getByTestId("key-refused").waitFor();
  await page.getByTestId("submit-denied").waitFor();
  assert.equal(await page.getByText("The server refused the key").count(), 1); // once: in the banner
  assert.equal(await page.getByTestId("api-error").count(), 0); // not again under the form
  await page.getByTestId("connection").filter({ hasText: "connected" }).waitFor(); // live again, reading anonymously
  await useKey(keys.operator);
  await page.getByTestId("role").filter({ hasText: "role operator" }).waitFor();
  expected = null;
});

await step("no view scrolls sideways at 360 px, the keys and a busy rig's queue too; axis positions apart", async () => {
  // an admin sees the list of keys; a rig with a scan running (its positions) and two waiting
  await useKey(keys.admin);
  await page.getByTestId("role").filter({ hasText: "role admin" }).waitFor();
  const auth = { Authorization: `Bearer ${keys.admin}` };
  const busy = [];
  for (const material of ["green-resin", "stainless-steel-brushed-sample-7", "black-velvet"]) {
    const r = await page.request.post(`${base}/api/jobs`, { data: { rig: "watch", material, n: 159, strategy: "uniform", plan: { start: -79, stop: 79, resolution: 1 } }, headers: auth });
    busy.push((await r.json()).id);
  }
  await page.setViewportSize({ width: 360, height: 800 });
  await page.goto(`${base}/#/`);
  await page.getByTestId("rig-watch").getByTestId("rig-job").waitFor();
  assert.equal(await page.getByTestId("rig-watch").getByTestId("queued").count(), 2);
  const axes = await page.getByTestId("rig-watch").getByTestId("position").textContent();
  assert.match(axes.trim(), /^(\w+ -?\d+\.\d\d° )*\w+ -?\d+\.\d\d°$/, `axis positions run together: ${axes}`);
  const content = { "#/": "rig-watch", "#/keys": "key-list", "#/wall": "wall-sim", "#/new": "material-mode", "#/archive": "scans", [new URL(jobUrl).hash]: "viewer" };
  for (const [hash, testid] of Object.entries(content)) {
    await page.goto(`${base}/${hash}`);
    await page.getByTestId(testid).first().waitFor(); // the view's content is in, not only its frame
    await page.waitForLoadState("networkidle");
    const [scroll, width] = await page.evaluate(() => [document.documentElement.scrollWidth, window.innerWidth]);
    assert.ok(scroll <= width, `${hash}: the page is ${scroll} px wide in a ${width} px window`);
    if (hash === "#/keys" || hash === "#/") {
      // nothing scrolls inside either: the list of keys and the queue fit the window
      const inner = await page.evaluate(() => [...document.querySelectorAll(".table-wrap, table")].map((e) => [e.scrollWidth, e.clientWidth]));
      for (const [w, c] of inner) assert.ok(w <= c + 1, `${hash}: a table ${w} px wide in ${c} px`);
    }
  }
  for (const id of busy) await page.request.post(`${base}/api/jobs/${id}/cancel`, { headers: auth });
  await useKey(keys.operator);
  await page.getByTestId("role").filter({ hasText: "role operator" }).waitFor();
  await page.setViewportSize({ width: 360, height: 800 });
  await page.goto(`${base}/${new URL(jobUrl).hash}`);
  await page.getByTestId("viewer").waitFor();
  await shot("narrow-scan");
  // the other end: the wall takes a 1920 px screen whole (it stopped at 1280 px), the other views keep a column
  await page.setViewportSize({ width: 1920, height: 1080 });
  await page.goto(`${base}/#/wall`);
  await page.getByTestId("wall-sim").waitFor();
  const wall = await page.getByTestId("wall").evaluate((e) => e.getBoundingClientRect().width);
  assert.ok(wall >= 1880, `the wall is ${wall} px wide on a 1920 px screen`);
  await page.goto(`${base}/#/archive`);
  await page.getByTestId("scans").waitFor();
  assert.equal(await page.locator("main").evaluate((e) => getComputedStyle(e).maxWidth), "1280px"); // a page's column
  await page.setViewportSize({ width: 1280, height: 900 });
});

await step("axe finds no serious or critical violation in any view, light or dark (printed: what it finds)", async () => {
  const axe = join(here, "..", "node_modules", "axe-core", "axe.min.js");
  const views = ["#/", "#/wall", "#/new", "#/archive", "#/keys", new URL(jobUrl).hash, new URL(hemisphereUrl).hash,
    new URL(compareUrl).hash, "#/nowhere"];
  const found = [];
  for (const scheme of ["light", "dark"]) {
    await page.emulateMedia({ colorScheme: scheme });
    for (const hash of views) {
      await page.goto(`${base}/${hash}`);
      await page.waitForLoadState("networkidle");
      await page.addScriptTag({ path: axe });
      const result = await page.evaluate(async () => {
        const r = await globalThis.axe.run(document, { runOnly: ["wcag2a", "wcag2aa", "best-practice"] });
        return r.violations.map((v) => ({ id: v.id, impact: v.impact, nodes: v.nodes.length, target: v.nodes[0]?.target?.join(" ") }));
      });
      for (const v of result) found.push({ scheme, hash, ...v });
    }
    // a hovered archive row (its tint under the status: completed was 4.42:1), one row of each status
    await page.goto(`${base}/#/archive`);
    await page.getByTestId("scans").waitFor();
    await page.addScriptTag({ path: axe });
    const rows = page.getByTestId("scans").locator("tbody tr");
    const seen = new Set();
    for (let i = 0; i < (await rows.count()); i++) {
      const status = await rows.nth(i).locator("td.state").textContent();
      if (seen.has(status)) continue;
      seen.add(status);
      await rows.nth(i).hover();
      const result = await page.evaluate(async (n) => {
        const row = document.querySelectorAll('[data-testid="scans"] tbody tr')[n];
        const r = await globalThis.axe.run(row, { runOnly: ["color-contrast"] });
        return r.violations.map((v) => ({ id: v.id, impact: v.impact, nodes: v.nodes.length, target: v.nodes[0]?.target?.join(" ") }));
      }, i);
      for (const v of result) found.push({ scheme, hash: `#/archive, a hovered ${status} row`, ...v });
    }
    assert.ok(seen.size >= 3, [...seen].join(", "));
  }
  await page.emulateMedia({ colorScheme: "light" });
  const bad = found.filter((v) => v.impact === "serious" || v.impact === "critical");
  const minor = found.length - bad.length;
  console.log(`     axe over ${views.length} views x 2 themes: ${bad.length} serious or critical, ${minor} moderate or minor` +
    (minor ? ` (${[...new Set(found.filter((v) => !bad.includes(v)).map((v) => `${v.id} on ${v.hash} ${v.scheme}`))].join(", ")})` : ""));
  assert.deepEqual(bad, []);
});

await step("the tutorial's first scan, as the docs show it: key, form, a scan running and completed, lightbox, archive", async () => {
  await useKey(keys.operator);
  await page.getByTestId("role").filter({ hasText: "role operator" }).waitFor();
  await docShot("keys");
  await page.goto(`${base}/#/new`);
  await page.getByTestId("rig").selectOption("tour");
  await page.getByTestId("material-mode").waitFor();
  await page.getByTestId("material").selectOption("green-resin");
  await page.getByRole("button", { name: "the paper's setup" }).click();
  assert.equal(await page.getByTestId("n").inputValue(), "30");
  await page.getByTestId("estimate").waitFor();
  await docShot("new-scan");
  await page.getByTestId("submit").click();
  await page.waitForURL(/#\/job\/\d+/);
  // a few samples in (the placement plot and the newest image filled), well before the end
  await page.getByTestId("job-done").filter({ hasText: /^(1[0-9]|2[0-8]) \/ 30 samples/ }).waitFor({ timeout: 120000 });
  await page.getByTestId("cylinder").waitFor();
  await docShot("scan-running");
  await page.getByTestId("job-state").filter({ hasText: "completed" }).waitFor({ timeout: 120000 });
  await page.getByTestId("job-done").filter({ hasText: "30 / 30 samples (100 %)" }).waitFor();
  await page.waitForFunction(() => document.querySelectorAll('[data-testid="placement"] .scatterlayer .trace:nth-of-type(2) .points path').length === 30);
  await page.getByTestId("cylinder").waitFor();
  await page.getByTestId("placement").evaluate((e) => e.scrollIntoView({ block: "start" })); // the plot and the cylinder
  await docShot("scan-complete");
  const thumb = page.locator(".thumbs figure").nth(12);
  await thumb.scrollIntoViewIfNeeded();
  await thumb.locator("button.thumb").click();
  await page.getByTestId("lightbox-viewer-caption").waitFor();
  await page.waitForFunction(() => [...document.querySelectorAll('[data-testid="lightbox"] img')].every((i) => i.complete && i.naturalWidth > 0));
  await docShot("lightbox");
  await page.keyboard.press("Escape");
  await page.goto(`${base}/#/archive`);
  await page.getByTestId("scans").locator("tbody tr").nth(5).waitFor(); // the scans of the steps before
  await docShot("archive");
});

await step("the first load: the entry chunk is small and compressed, plotly comes only with a plot (printed: first paint)", async () => {
  // a browser of its own with an empty cache per load: what a newcomer's first visit costs
  const browser = await chromium.launch({ executablePath: process.env.CHROMIUM ?? "/usr/bin/chromium", args: CHROMIUM_FLAGS });
  const median = (xs) => [...xs].sort((a, b) => a - b)[Math.floor(xs.length / 2)];
  async function load(path, network, drawn = null) {
    const ctx = await browser.newContext({ viewport: { width: 1280, height: 900 } });
    const p = await ctx.newPage();
    if (network) {
      const cdp = await ctx.newCDPSession(p);
      await cdp.send("Network.enable");
      await cdp.send("Network.emulateNetworkConditions", { offline: false, ...network });
    }
    await p.goto(`${base}${path}`, { waitUntil: "load" });
    await p.waitForFunction(() => performance.getEntriesByName("first-contentful-paint").length > 0);
    if (drawn) await p.locator(`[data-testid="${drawn}"] .scatterlayer`).waitFor();
    const measured = await p.evaluate(() => ({
      paint: performance.getEntriesByName("first-contentful-paint")[0].startTime,
      scripts: performance.getEntriesByType("resource").filter((r) => r.name.endsWith(".js"))
        .map((r) => ({ name: r.name.split("/").pop(), sent: r.encodedBodySize, size: r.decodedBodySize, start: r.startTime })),
      api: performance.getEntriesByType("resource").filter((r) => new URL(r.name).pathname.startsWith("/api/"))
        .map((r) => ({ path: new URL(r.name).pathname, start: r.startTime, end: r.responseEnd })),
    }));
    await ctx.close();
    return measured;
  }
  const loopback = [];
  for (let i = 0; i < 5; i++) loopback.push(await load("/#/"));
  const slow = [];
  const fiveMbit = { latency: 100, downloadThroughput: (5e6 / 8), uploadThroughput: (5e6 / 8) };
  for (let i = 0; i < 3; i++) slow.push(await load("/#/", fiveMbit));
  const entry = loopback[0].scripts.find((r) => r.name.startsWith("index-"));
  assert.ok(entry, `no entry chunk among ${JSON.stringify(loopback[0].scripts)}`);
  assert.ok(entry.sent < entry.size, `the entry chunk came uncompressed (${entry.sent} bytes)`);
  assert.ok(!loopback[0].scripts.some((r) => r.name.startsWith("plotly")), "the rigs view (no plot) loaded plotly");
  const withPlot = await load(`/${new URL(jobUrl).hash}`, null, "placement"); // the first scan's page and its plot
  const plotly = withPlot.scripts.find((r) => r.name.startsWith("plotly"));
  assert.ok(plotly && plotly.sent < plotly.size, "the plot's view did not load plotly, or loaded it uncompressed");
  // on a slow link the scan page asks for plotly at once, beside its first requests, not after a chain of them
  const slowPlot = await load(`/${new URL(jobUrl).hash}`, fiveMbit, "placement");
  const asked = slowPlot.scripts.find((r) => r.name.startsWith("plotly")).start;
  const before = slowPlot.api.filter((r) => r.end <= asked).map((r) => r.path);
  console.log(`     the scan page asks for plotly ${Math.round(asked)} ms after navigation (5 Mbit/s, 100 ms RTT), after ${before.length} API answers`);
  assert.ok(before.filter((path) => !["/api/me", "/api/session"].includes(path)).length === 0, `plotly waited for ${before.join(", ")}`);
  const kB = (n) => `${(n / 1024).toFixed(1)} kB`;
  const numbers = {
    first_paint_loopback_ms: Math.round(median(loopback.map((l) => l.paint))),
    first_paint_5mbit_100ms_ms: Math.round(median(slow.map((l) => l.paint))),
    entry_chunk_sent_bytes: entry.sent,
    entry_chunk_bytes: entry.size,
    plotly_chunk_sent_bytes: plotly?.sent ?? null,
  };
  console.log(`     first paint (median, empty cache): ${numbers.first_paint_loopback_ms} ms on loopback (5 loads), ` +
    `${numbers.first_paint_5mbit_100ms_ms} ms at 5 Mbit/s with 100 ms RTT (3 loads)`);
  console.log(`     entry chunk ${kB(entry.sent)} sent (${kB(entry.size)} unpacked); plotly ${plotly ? `${kB(plotly.sent)} sent, only on a view with a plot` : "not loaded"}`);
  writeFileSync(join(results, "first-load.json"), `${JSON.stringify(numbers, null, 2)}\n`);
  await browser.close();
});

await step("watching a 272-sample hemisphere scan start to end costs under 2 MB besides its thumbnails, each fetched once (printed: requests and bytes)", async () => {
  // a newcomer's browser (empty cache) on the scan's page from its first sample to its last
  const browser = await chromium.launch({ executablePath: process.env.CHROMIUM ?? "/usr/bin/chromium", args: CHROMIUM_FLAGS });
  const ctx = await browser.newContext({ viewport: { width: 1280, height: 900 } });
  await ctx.addInitScript((key) => localStorage.setItem("btfscan-key", key), keys.operator);
  const p = await ctx.newPage();
  p.on("console", (m) => m.type() === "error" && problems.push(`console (${current}): ${m.text()} ${m.location()?.url ?? ""}`));
  p.on("request", (q) => addresses.push(q.url()));
  const got = []; // [what, bytes on the wire, url]
  const received = []; // the order of every sample the page was sent
  p.on("requestfinished", async (q) => {
    const { responseBodySize, responseHeadersSize } = await q.sizes();
    const path = new URL(q.url()).pathname;
    if (/^\/api\/scans\/\d+\/samples$/.test(path)) received.push(...(await (await q.response()).json()).map((s) => s.order));
    got.push([path.startsWith("/api/") ? path.replace(/\/\d+/g, "/N") : "the page and its code", responseBodySize + responseHeadersSize, q.url()]);
  });
  const rings = { theta_step: 30, theta_max: 60 };
  const r = await p.request.post(`${base}/api/jobs`, { data: { rig: "watch", material: "random:5", n: 272, strategy: "adaptive", plan: { kind: "hemisphere", lights: rings, views: rings } }, headers: { Authorization: `Bearer ${keys.operator}` } });
  assert.equal(r.status(), 201, await r.text());
  const job = await r.json();
  await p.goto(`${base}/#/job/${job.id}`);
  await p.getByTestId("job-state").filter({ hasText: "completed" }).waitFor({ timeout: 600000 });
  await p.getByTestId("job-done").filter({ hasText: "272 / 272 samples" }).waitFor();
  await p.waitForFunction(() => document.querySelector('[data-testid="sphere"]')?.naturalWidth === 256); // the last preview
  await new Promise((w) => setTimeout(w, 1000)); // what the last answers still bring
  await browser.close();
  const sum = (rows) => rows.reduce((n, [, b]) => n + b, 0);
  const thumbs = got.filter(([what]) => what.endsWith("/thumbnail.png"));
  const api = got.filter(([what]) => what.startsWith("/api/") && !what.endsWith("/thumbnail.png"));
  const by = {};
  for (const [what, bytes] of api) by[what] = [(by[what]?.[0] ?? 0) + 1, (by[what]?.[1] ?? 0) + bytes];
  const kB = (n) => `${Math.round(n / 1024)} kB`;
  console.log(`     ${api.length} API requests, ${kB(sum(api))} besides the thumbnails (${kB(sum(got.filter(([w]) => !w.startsWith("/api/"))))} the page and its code); ${thumbs.length} thumbnails, ${kB(sum(thumbs))}`);
  for (const [what, [n, bytes]] of Object.entries(by).sort((a, b) => b[1][1] - a[1][1]).slice(0, 4)) console.log(`       ${n} x ${what}: ${kB(bytes)}`);
  assert.ok(sum(api) < 2 * 1024 * 1024, `${kB(sum(api))} of API answers besides the thumbnails`);
  assert.equal(new Set(thumbs.map(([, , url]) => url)).size, thumbs.length, "a thumbnail fetched twice");
  assert.equal(by["/api/jobs/N/plan"]?.[0], 1, "the plan asked for more than once");
  // each sample sent once: the page asks for those after the last it holds, not the whole list again
  assert.equal(received.length, new Set(received).size, `${received.length - new Set(received).size} samples sent again`);
  assert.equal(new Set(received).size, 272);
  writeFileSync(join(results, "watch-scan.json"), `${JSON.stringify({ api_requests: api.length, api_bytes: sum(api), thumbnails: thumbs.length, thumbnail_bytes: sum(thumbs), by }, null, 2)}\n`);
});

await step("no console errors, and no key in any address (request, download, WebSocket) or console line", async () => {
  assert.deepEqual(problems, []);
  assert.ok(sockets.length > 0);
  assert.deepEqual(sockets.filter((u) => /[?&]key=/.test(u)), []);
  // images and downloads read with the session's cookie (HttpOnly): the key is in no address, even when the
  // server was down and the browser logged each failed image
  const key = /btf_[A-Za-z0-9_-]{20,}|[?&]key=/;
  assert.ok(addresses.filter((a) => a.includes("/thumbnail.png")).length > 0);
  assert.deepEqual([...new Set(addresses.filter((a) => key.test(a)))].slice(0, 5), []);
});

await context.close();
await stopServer(server);
rmSync(work, { recursive: true, force: true });
process.exit(failed ? 1 : 0);
