// Drive the built page in headless Chromium (Debian's package, through playwright-core; no browser
// download) for tests/test_web_page.py and benchmarks/web.py:
//   node web/test/drive_page.mjs job.json result.json
// job: {url, chromium, labels, frames, z_b64 (float32 k x latent), timing_runs, shots_dir, shot_frames,
//       character (a .glb path, optional)}. result: console errors, the page's arrays (base64), timings.
import { readFileSync, writeFileSync, mkdtempSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { chromium } from "playwright-core";

const FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
  "--disable-background-networking", "--disable-component-update", "--disable-sync"];

const job = JSON.parse(readFileSync(process.argv[2], "utf8"));
const userDataDir = mkdtempSync(join(tmpdir(), "facemotion-chromium-"));
const errors = [];
const result = { errors };
let context;
try {
  context = await chromium.launchPersistentContext(userDataDir, {
    executablePath: job.chromium || "/usr/bin/chromium", headless: true, args: FLAGS,
    viewport: { width: 960, height: 640 }, timeout: 120000,
  });
  const page = context.pages()[0] || (await context.newPage());
  page.on("console", (m) => { if (m.type() === "error") errors.push(`console: ${m.text()}`); });
  page.on("pageerror", (e) => errors.push(`pageerror: ${e.message}`));
  page.on("response", (r) => { if (r.status() >= 400) errors.push(`HTTP ${r.status()}: ${r.url()}`); });
  page.on("requestfailed", (r) => errors.push(`request failed: ${r.url()} ${r.failure()?.errorText}`));
  await page.goto(job.url, { waitUntil: "load", timeout: 120000 });
  await page.waitForFunction(() => window.facemotion !== undefined, null, { timeout: 120000 });
  Object.assign(result, await page.evaluate(async () => {
    await window.facemotion.ready;
    return { crossOriginIsolated: globalThis.crossOriginIsolated, threads: document.getElementById("threads").textContent };
  }));
  result.generated = await page.evaluate(async ({ labels, frames, zB64 }) => {
    const raw = Uint8Array.from(atob(zB64), (c) => c.charCodeAt(0));
    const z = new Float32Array(raw.buffer);
    const fm = window.facemotion, r = await fm.generate({ labels, frames, z });
    return { T: r.T, track: fm.b64(r.track), vertices: fm.b64(r.vertices), weights: fm.b64(r.weights),
             coefficients: fm.b64(r.coefficients), ms: r.ms,
             glb: fm.b64(new Uint8Array(await fm.files.faceGlb(fm.pipeline.meta, fm.pipeline.a, r, r.T, 30))),
             csv: fm.files.arkitCsv(fm.pipeline.meta, fm.pipeline.a, r.weights, r.T, 30),
             json: fm.files.arkitJson(fm.pipeline.meta, r.weights, r.T, 30, r.labels) };
  }, { labels: job.labels, frames: job.frames, zB64: job.z_b64 });
  if (job.motions) { // the port alone: Python's generator outputs through srvf.js
    result.port_track = await page.evaluate(({ srvf_b64: srvfB64, amps, samples, labels, frames }) => {
      const raw = Uint8Array.from(atob(srvfB64), (c) => c.charCodeAt(0));
      const all = new Float32Array(raw.buffer), fm = window.facemotion, p = fm.pipeline, per = samples * p.D;
      const srvfs = amps.map((_, i) => all.subarray(i * per, (i + 1) * per));
      const track = fm.composeTrack({ srvfs, amps, samples, ids: p.labelIds(labels), labels: p.labels,
                                      prototypes: p.a.prototypes, neutral: p.neutralLandmarks, frames });
      return fm.b64(track);
    }, { ...job.motions, labels: job.labels, frames: job.motions.frames || job.frames });
  }
  if (job.seed_check !== undefined) {
    result.seeded = await page.evaluate(async ({ labels, frames, seed }) => {
      const fm = window.facemotion, r = await fm.generate({ labels, frames, seed });
      return { track: fm.b64(r.track), numpyNoise: r.numpyNoise };
    }, { labels: job.labels, frames: job.frames, seed: job.seed_check });
  }
  if (job.timing_runs !== 0) result.timings_ms = await page.evaluate(async ({ runs }) => {
    const fm = window.facemotion, out = {};
    for (const decode of ["onnx", "js"]) {
      const total = [], detail = [];
      await fm.pipeline.generate({ labels: ["neutral", "mouth_open"], frames: 30, seed: 0, decode }); // warm-up
      for (let i = 0; i < runs; i++) {
        const t0 = performance.now();
        const r = await fm.pipeline.generate({ labels: ["neutral", "mouth_open"], frames: 30, seed: i, decode });
        total.push(performance.now() - t0);
        detail.push(r.ms);
      }
      out[decode] = { total, detail };
    }
    return out;
  }, { runs: job.timing_runs || 5 });
  if (job.js_parity) {
    result.generated_js = await page.evaluate(async ({ labels, frames, zB64 }) => {
      const raw = Uint8Array.from(atob(zB64), (c) => c.charCodeAt(0));
      const fm = window.facemotion;
      const r = await fm.pipeline.generate({ labels, frames, z: new Float32Array(raw.buffer), decode: "js" });
      return { T: r.T, track: fm.b64(r.track), vertices: fm.b64(r.vertices), weights: fm.b64(r.weights) };
    }, { labels: job.labels, frames: job.frames, zB64: job.z_b64 });
  }
  if (job.shots_dir) {
    result.shots = [];
    await page.evaluate(async ({ labels, frames, zB64 }) => {
      const raw = Uint8Array.from(atob(zB64), (c) => c.charCodeAt(0));
      await window.facemotion.generate({ labels, frames, z: new Float32Array(raw.buffer) });
    }, { labels: job.labels, frames: job.frames, zB64: job.z_b64 });
    for (const t of job.shot_frames) {
      await page.evaluate((t) => window.facemotion.setFrame(t), t);
      const path = join(job.shots_dir, `frame${t}.png`);
      await page.locator("#view").screenshot({ path });
      result.shots.push(path);
    }
    if (job.page_shot) await page.screenshot({ path: job.page_shot });
  }
  if (job.character) {
    result.character = await page.evaluate(async ({ b64, frame }) => {
      const raw = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
      const fm = window.facemotion, ch = await fm.onCharacter(new Blob([raw]));
      fm.setFrame(frame);
      const meshes = [];
      ch.scene.traverse((o) => {
        if (!o.isMesh || !o.morphTargetDictionary) return;
        meshes.push(Object.fromEntries(Object.entries(o.morphTargetDictionary).map(([n, i]) => [n, o.morphTargetInfluences[i]])));
      });
      return { matched: ch.matched, meshes };
    }, { b64: readFileSync(job.character).toString("base64"), frame: job.character_frame || 0 });
    if (job.character_shot) await page.screenshot({ path: job.character_shot });
  }
} catch (e) {
  errors.push(`driver: ${e.stack || e}`);
} finally {
  if (context) await context.close();
  rmSync(userDataDir, { recursive: true, force: true });
}
writeFileSync(process.argv[3], JSON.stringify(result));
