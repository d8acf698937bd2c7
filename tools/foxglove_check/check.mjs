// The real-browser check of limbd's Foxglove compatibility: open a recording in the open-source
// Foxglove Studio (npm @foxglove/studio-base 1.48.0, its prebuilt browser bundle) in Debian's
// Chromium, print the Problems panel, save a screenshot of the limbd layout (3-D leg, joint
// angles, stride table, status), and count the leg's coloured pixels in the 3-D panel.
//
//   npm ci --prefix tools/browser && npm ci --prefix tools/foxglove_check
//   node tools/foxglove_check/check.mjs REC.mcap [--screenshot OUT.png] [--time SECONDS] [--json]
//   node tools/foxglove_check/check.mjs --live ws://127.0.0.1:8765 [--screenshot OUT.png] [--json]
//
// --live connects Studio to limbd's live view (`limbd run --foxglove`) instead of a file, and
// also checks that the leg moves (two screenshots of the 3-D panel differ). Studio 1.48 asks for
// the WebSocket subprotocol by its old name, foxglove.websocket.v1; the SDK's server (0.30) serves
// the same protocol under its new name, foxglove.sdk.v1, only. The page is given Studio's bundle
// with that one constant renamed (FoxgloveClient.SUPPORTED_SUBPROTOCOL) and nothing else; the
// current Foxglove app and Lichtblick >= 1.22 ask for foxglove.sdk.v1 themselves.
//
// Prints one JSON object (with --json) or a readable report; exit 0 when the recording opened
// with zero Problems and the leg is drawn, 1 otherwise, 2 for a usage error.
//
// Why this shape: studio-base ships `assets/index.js` as a UMD bundle that expects React 17 and
// ReactDOM 17 as the globals `react` / `react-dom` and puts its exports (App,
// RemoteDataSourceFactory, initI18n, ...) on `window`. A small page renders App with the remote-
// file data source, an in-memory layout storage holding foxglove/limbd-layout.json and an
// in-memory app configuration; the deep link `?ds=remote-file&ds.url=...&layoutId=limbd&time=...`
// opens the file over HTTP (the server answers Range requests, as the data source needs) and
// selects the layout. WebGL runs on SwiftShader (no GPU here), hence no --disable-gpu.
import { createReadStream, existsSync, readFileSync, statSync } from "node:fs";
import { createServer } from "node:http";
import { createRequire } from "node:module";
import { basename, dirname, extname, join, resolve } from "node:path";
import { fileURLToPath } from "node:url";
import { mkdirSync, mkdtempSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";

const here = dirname(fileURLToPath(import.meta.url));
const repo = resolve(here, "..", "..");
const requireHere = createRequire(import.meta.url);
const requireBrowser = createRequire(join(repo, "tools", "browser", "package.json"));

function usage(msg) {
  process.stderr.write(`check.mjs: ${msg}\n`);
  process.exit(2);
}

const args = process.argv.slice(2);
const targets = []; // {kind: "file", path} | {kind: "live", url}, checked in this order in one browser
let screenshot;
let outDir = join(repo, "out");
let timeS;
let asJson = false;
let layoutPath = join(repo, "foxglove", "limbd-layout.json");
let timeoutS = 240;
let legWaitS = 30; // after loading: how long the 3-D panel may take to draw the leg
for (let i = 0; i < args.length; i++) {
  const a = args[i];
  if (a === "--screenshot") screenshot = resolve(args[++i] ?? usage("--screenshot needs a path"));
  else if (a === "--out-dir") outDir = resolve(args[++i] ?? usage("--out-dir needs a path"));
  else if (a === "--time") timeS = Number(args[++i]);
  else if (a === "--json") asJson = true;
  else if (a === "--layout") layoutPath = resolve(args[++i] ?? usage("--layout needs a path"));
  else if (a === "--timeout") timeoutS = Number(args[++i]);
  else if (a === "--leg-wait") legWaitS = Number(args[++i]);
  else if (a === "--live") targets.push({ kind: "live", url: args[++i] ?? usage("--live needs ws://HOST:PORT") });
  else if (a.startsWith("-")) usage(`unknown option ${a}`);
  else targets.push({ kind: "file", path: resolve(a) });
}
if (!targets.length) {
  usage("usage: check.mjs REC.mcap... [--live ws://HOST:PORT] [--screenshot OUT.png | --out-dir DIR] [--time S] [--json]");
}
if (screenshot !== undefined && targets.length > 1) usage("--screenshot names one file: use --out-dir with several targets");
for (const t of targets) {
  if (t.kind === "file" && !existsSync(t.path)) usage(`${t.path}: no such file`);
  if (t.kind === "live" && !/^wss?:\/\/[^/]+/.test(t.url)) usage(`--live needs ws://HOST:PORT, not ${t.url}`);
}
if (timeS !== undefined && !(timeS >= 0)) usage("--time needs seconds >= 0 (from the recording's start)");

let puppeteer;
let studioAssets;
let reactUmd;
let reactDomUmd;
try {
  puppeteer = requireBrowser("puppeteer-core");
  studioAssets = join(dirname(requireHere.resolve("@foxglove/studio-base/package.json")), "assets");
  reactUmd = requireHere.resolve("react/umd/react.production.min.js");
  reactDomUmd = requireHere.resolve("react-dom/umd/react-dom.production.min.js");
} catch (e) {
  usage(`missing npm packages (npm ci --prefix tools/browser && npm ci --prefix tools/foxglove_check): ${e.message}`);
}
const layout = JSON.parse(readFileSync(layoutPath, "utf8"));
const studioVersion = requireHere("@foxglove/studio-base/package.json").version;

const page = (live) => `<!doctype html>
<html><head><meta charset="utf-8"><title>limbd in Foxglove Studio ${studioVersion}</title>
<style>html,body,#root{margin:0;height:100%;width:100%}</style>
<script src="/react.js"></script><script src="/react-dom.js"></script>
<script>window.react = window.React; window["react-dom"] = window.ReactDOM;</script>
<script src="/assets/index.js${live ? "?live=1" : ""}"></script>
</head><body><div id="root"></div>
<script>
(async () => {
  const layoutData = await (await fetch("/layout.json")).json();
  const now = new Date().toISOString();
  const layouts = new Map([["limbd", {
    id: "limbd", name: "limbd", permission: "CREATOR_WRITE",
    baseline: { data: layoutData, savedAt: now }, working: undefined, syncInfo: undefined,
  }]]);
  const layoutStorage = {  // in memory, every namespace alike
    async list() { return [...layouts.values()]; },
    async get(_ns, id) { return layouts.get(id); },
    async put(_ns, layout) { layouts.set(layout.id, layout); return layout; },
    async delete(_ns, id) { layouts.delete(id); },
    async importLayouts() {},
    async migrateUnnamespacedLayouts() {},
  };
  const values = new Map();
  const listeners = new Map();
  const appConfiguration = {
    get: (k) => values.get(k),
    async set(k, v) { values.set(k, v); for (const cb of listeners.get(k) ?? []) cb(v); },
    addChangeListener(k, cb) { listeners.set(k, [...(listeners.get(k) ?? []), cb]); },
    removeChangeListener(k, cb) { listeners.set(k, (listeners.get(k) ?? []).filter((c) => c !== cb)); },
  };
  await window.initI18n();
  const e = window.React.createElement;
  window.ReactDOM.render(e(window.App, {
    deepLinks: [window.location.href],
    dataSources: [new window.RemoteDataSourceFactory(), new window.FoxgloveWebSocketDataSourceFactory()],
    appConfiguration, layoutStorage, extensionLoaders: [], enableGlobalCss: true,
  }), document.getElementById("root"));
})().catch((err) => { window.__limbdError = String(err && err.stack || err); });
</script></body></html>`;

const TYPES = { ".js": "text/javascript", ".wasm": "application/wasm", ".json": "application/json",
  ".png": "image/png", ".svg": "image/svg+xml", ".woff2": "font/woff2", ".ttf": "font/ttf", ".html": "text/html" };

function sendFile(req, res, path, cache = false) {
  let size;
  try { size = statSync(path).size; } catch { res.writeHead(404).end(); return; }
  const headers = { "Content-Type": TYPES[extname(path)] ?? "application/octet-stream", "Accept-Ranges": "bytes",
    "Access-Control-Allow-Origin": "*", ...(cache ? { "Cache-Control": "max-age=3600" } : {}) };
  const m = /^bytes=(\d*)-(\d*)$/.exec(req.headers.range ?? "");
  if (m) {
    let start = m[1] === "" ? size - Number(m[2]) : Number(m[1]);
    let end = m[1] === "" || m[2] === "" ? size - 1 : Math.min(Number(m[2]), size - 1);
    if (start > end || start >= size) { res.writeHead(416, { "Content-Range": `bytes */${size}` }).end(); return; }
    res.writeHead(206, { ...headers, "Content-Range": `bytes ${start}-${end}/${size}`, "Content-Length": end - start + 1 });
    if (req.method === "HEAD") { res.end(); return; }
    createReadStream(path, { start, end }).pipe(res);
    return;
  }
  res.writeHead(200, { ...headers, "Content-Length": size });
  if (req.method === "HEAD") { res.end(); return; }
  createReadStream(path).pipe(res);
}

const served = new Map(targets.filter((t) => t.kind === "file").map((t, i) => {
  const name = `${i}-${basename(t.path).replace(/[^A-Za-z0-9._-]/g, "_").replace(/(\.mcap)?$/, ".mcap")}`;
  t.name = name;
  return [`/rec/${name}`, t.path];
}));
let liveText;
const server = createServer((req, res) => {
  const url = new URL(req.url, "http://x");
  const p = decodeURIComponent(url.pathname);
  if (p === "/") { res.writeHead(200, { "Content-Type": "text/html" }).end(page(url.searchParams.has("ds.live"))); return; }
  if (p === "/react.js") return sendFile(req, res, reactUmd);
  if (p === "/react-dom.js") return sendFile(req, res, reactDomUmd);
  if (p === "/layout.json") return sendFile(req, res, layoutPath);
  if (served.has(p)) return sendFile(req, res, served.get(p));
  if (p === "/assets/index.js" && url.searchParams.has("live")) {
    liveText ??= liveBundle();
    res.writeHead(200, { "Content-Type": "text/javascript", "Cache-Control": "max-age=3600" }).end(liveText);
    return;
  }
  if (p.startsWith("/assets/") && !p.includes("..")) return sendFile(req, res, join(studioAssets, p.slice(8)), true);
  res.writeHead(404).end();
});
await new Promise((ok) => server.listen(0, "127.0.0.1", ok));
const base = `http://127.0.0.1:${server.address().port}`;

// The recording's start (from its MCAP summary is not worth a parser here): Studio seeks to
// `time`; without it, it shows the start. --time is relative, so the page reports the start first.
const profile = mkdtempSync(join(tmpdir(), "limbd-foxglove-"));
const browser = await puppeteer.launch({
  executablePath: process.env.CHROMIUM ?? "/usr/bin/chromium",
  headless: true,
  args: ["--no-sandbox", "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", `--user-data-dir=${profile}`,
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--window-size=1600,1000"],
  defaultViewport: { width: 1600, height: 1000 },
  userDataDir: profile,
});
const t0 = Date.now();
const step = (what) => {
  if (process.env.LIMBD_CHECK_VERBOSE) process.stderr.write(`${((Date.now() - t0) / 1000).toFixed(1)} s: ${what}\n`);
};
const results = [];
try {
  for (const [i, target] of targets.entries()) {
    const stem = target.kind === "file" ? basename(target.path).replace(/\.mcap$/, "") : `live-${i}`;
    const shot = screenshot ?? join(outDir, `foxglove-${stem}.png`);
    results.push(await checkOne(target, shot));
  }
} finally {
  await browser.close();
  server.close();
  rmSync(profile, { recursive: true, force: true });
}
let ok = true;
for (const result of results) {
  const live = result.live;
  const passed = !result.error && result.problems.length === 0 && result.leg_drawn && (!live || result.leg_moving);
  ok &&= passed;
  if (asJson) { process.stdout.write(JSON.stringify({ ...result, passed }) + "\n"); continue; }
  process.stdout.write(`${result.studio}: ${result.recording}\n`);
  if (result.error) { process.stdout.write(`  error: ${result.error}\n`); continue; }
  process.stdout.write(`  Problems (${result.problems.length}):${result.problems.length ? "" : " none"}\n`);
  for (const p of result.problems) process.stdout.write(`    - ${p}\n`);
  process.stdout.write(`  3-D leg: ${result.leg_drawn ? "drawn" : "NOT drawn"} (pixels ${JSON.stringify(result.leg_pixels)})` +
    (live ? `, ${result.leg_moving ? "moving" : "NOT moving"}` : "") + "\n");
  process.stdout.write(`  screenshot: ${result.screenshot}${result.screenshot_3d ? `, 3-D panel: ${result.screenshot_3d}` : ""}\n`);
}
process.exit(ok ? 0 : 1);

/** One recording (or live connection) in a fresh tab of the shared browser. */
async function checkOne(target, screenshot) {
  const live = target.kind === "live";
  const what = live ? target.url : target.path;
  const consoleErrors = [];
  const page = await browser.newPage();
  page.on("pageerror", (err) => consoleErrors.push(`pageerror: ${err.message}`));
  page.on("console", (msg) => { if (msg.type() === "error") consoleErrors.push(msg.text()); });
  try {
    const deadline = Date.now() + timeoutS * 1000;
    const left = () => Math.max(1000, deadline - Date.now());
    let link = live
      ? `${base}/?ds=foxglove-websocket&ds.url=${encodeURIComponent(target.url)}&ds.live=1&layoutId=limbd`
      : `${base}/?ds=remote-file&ds.url=${encodeURIComponent(`${base}/rec/${target.name}`)}&layoutId=limbd`;
    if (timeS !== undefined && !live) {
      const start = mcapStartNs(target.path);
      const t = new Date(Number((start + BigInt(Math.round(timeS * 1e9))) / 1000000n)).toISOString();
      link += `&time=${encodeURIComponent(t)}`;
    }
    step(`${what}: opening`);
    await page.goto(link, { waitUntil: "load", timeout: left() });
    step("page loaded");
    // The data source sidebar shows its Problems tab once a player exists.
    const tab = await page.waitForFunction(() => {
      if (window.__limbdError) return "error";
      return [...document.querySelectorAll('[role="tab"]')].some((t) => t.textContent.startsWith("Problems")) && "ok";
    }, { timeout: left(), polling: 200 });
    if ((await tab.jsonValue()) === "error") throw new Error(await page.evaluate(() => window.__limbdError));
    step("player up");
    // Loaded: the sidebar's spinner is gone.
    await page.waitForFunction(() => !document.querySelector('[role="progressbar"]'), { timeout: left(), polling: 250 });
    step("data loaded");
    // Let the panels draw the frame at the seek time: wait until the 3-D panel shows the leg
    // (or --leg-wait has passed), checked on screenshots of its area.
    const panel3d = await find3dPanel(page);
    let pixels = { thigh: 0, shank: 0, foot: 0 };
    const legDeadline = Math.min(deadline, Date.now() + legWaitS * 1000);
    while (Date.now() < legDeadline) {
      pixels = await countLeg(page, panel3d);
      if (legDrawn(pixels)) break;
      await new Promise((ok) => setTimeout(ok, 500));
    }
    step(`leg ${JSON.stringify(pixels)}`);
    let moving = null;
    if (live && panel3d) { // live: the leg must move between two looks at the panel
      const a = await page.screenshot({ clip: panel3d, encoding: "base64" });
      await new Promise((ok) => setTimeout(ok, 1000));
      const b = await page.screenshot({ clip: panel3d, encoding: "base64" });
      moving = a !== b;
    }
    await new Promise((ok) => setTimeout(ok, 1500)); // the plots finish their preload (cosmetic)
    await page.evaluate(() => {
      const t = [...document.querySelectorAll('[role="tab"]')].find((x) => x.textContent.startsWith("Problems"));
      t.click();
    });
    await page.waitForFunction(() => document.body.innerText.includes("No problems found") ||
      document.querySelectorAll(".MuiListItemText-primary").length > 0, { timeout: left(), polling: 200 });
    const problems = await page.evaluate(() => {
      if (document.body.innerText.includes("No problems found")) return [];
      const tab = [...document.querySelectorAll('[role="tab"]')].find((x) => x.textContent.startsWith("Problems"));
      const panel = tab.closest('[class*="MuiStack"]')?.parentElement ?? document.body;
      return [...panel.querySelectorAll(".MuiListItemText-primary")].map((n) => n.textContent);
    });
    step("problems read");
    mkdirSync(dirname(screenshot), { recursive: true });
    await page.screenshot({ path: screenshot });
    const shot3d = screenshot.replace(/\.png$/, "") + "-3d.png";
    if (panel3d) await page.screenshot({ path: shot3d, clip: panel3d });
    return {
      studio: `@foxglove/studio-base ${studioVersion}`, recording: what, live, problems, leg_pixels: pixels,
      leg_drawn: legDrawn(pixels), ...(live ? { leg_moving: moving } : {}),
      screenshot, screenshot_3d: panel3d ? shot3d : null, console_errors: consoleErrors.slice(0, 20),
    };
  } catch (err) {
    return { studio: `@foxglove/studio-base ${studioVersion}`, recording: what, live,
      error: String(err && err.message || err), console_errors: consoleErrors.slice(0, 20) };
  } finally {
    await page.close();
  }
}

// ---------------------------------------------------------------------------------------------

/** Studio's bundle with FoxgloveClient's subprotocol constant renamed (see the header). */
function liveBundle() {
  const old = 'FoxgloveClient.SUPPORTED_SUBPROTOCOL = "foxglove.websocket.v1";';
  const text = readFileSync(join(studioAssets, "index.js"), "utf8");
  if (text.split(old).length !== 2) throw new Error("studio-base bundle: the subprotocol constant is not there once");
  return text.replace(old, 'FoxgloveClient.SUPPORTED_SUBPROTOCOL = "foxglove.sdk.v1";');
}

/** The three segments are on screen: thresholds well above what the grid and the frame axes alone
 * give (a 0.1 recording, whose channels Studio drops, shows ~60 "thigh-blue" grid pixels). */
function legDrawn(n) {
  return n.thigh > 2000 && n.shank > 500 && n.foot > 100;
}

/** The 3-D panel's area (the largest canvas inside the panel whose id starts with "3D!"). */
async function find3dPanel(page) {
  return page.evaluate(() => {
    const canvases = [...document.querySelectorAll("canvas")].map((c) => c.getBoundingClientRect())
      .filter((r) => r.width > 100 && r.height > 100);
    // The layout puts the 3-D panel on the left half: the left-most large canvas.
    canvases.sort((a, b) => a.left - b.left || b.width * b.height - a.width * a.height);
    const r = canvases[0];
    return r ? { x: r.left, y: r.top, width: r.width, height: r.height } : null;
  });
}

/** Pixels of the three segment colours (limbd/sinks/foxglove.py COLORS, lit) in the 3-D panel. */
async function countLeg(page, clip) {
  if (!clip) return { thigh: 0, shank: 0, foot: 0 };
  const png = await page.screenshot({ clip, encoding: "base64" });
  return page.evaluate(async (b64) => {
    const img = new Image();
    img.src = `data:image/png;base64,${b64}`;
    await img.decode();
    const c = document.createElement("canvas");
    c.width = img.width; c.height = img.height;
    const ctx = c.getContext("2d");
    ctx.drawImage(img, 0, 0);
    const d = ctx.getImageData(0, 0, c.width, c.height).data;
    const n = { thigh: 0, shank: 0, foot: 0 };
    for (let i = 0; i < d.length; i += 4) {
      const r = d[i], g = d[i + 1], b = d[i + 2];
      const max = Math.max(r, g, b), min = Math.min(r, g, b);
      if (max < 60 || max - min < 60) continue; // grey, dark: grid, background, axes labels
      let h;
      if (max === r) h = ((g - b) / (max - min)) * 60;
      else if (max === g) h = (2 + (b - r) / (max - min)) * 60;
      else h = (4 + (r - g) / (max - min)) * 60;
      if (h < 0) h += 360;
      if (h >= 200 && h <= 225) n.thigh++; // 0.2, 0.6, 1.0: hue 210
      else if (h >= 135 && h <= 165) n.shank++; // 0.1, 0.8, 0.45: hue 150
      else if (h >= 20 && h <= 38) n.foot++; // 1.0, 0.55, 0.15: hue 28
    }
    return n;
  }, png);
}

/** The first message time of an MCAP file: the Statistics record's message_start_time, or the
 * log time of the first Message record (a linear scan of an unchunked file is not needed: limbd
 * always writes a summary on a finished file). */
function mcapStartNs(path) {
  const buf = readFileSync(path);
  // Footer: last 8 magic + 28-byte footer record; summary_start at footer+9.
  const footer = buf.length - 8 - 29;
  if (buf[footer] !== 0x02) throw new Error("no MCAP footer (an unfinished .part?)");
  let off = Number(buf.readBigUInt64LE(footer + 9));
  if (off === 0) throw new Error("no MCAP summary section");
  while (off < footer) {
    const op = buf[off];
    const len = Number(buf.readBigUInt64LE(off + 1));
    if (op === 0x0b) return buf.readBigUInt64LE(off + 9 + 8 + 2 + 4 + 4 + 4 + 4); // Statistics: message_start_time
    off += 9 + len;
  }
  throw new Error("no Statistics record");
}
