// Load an HTML file in Debian's headless Chromium and report what a person would see.
//
//   node tools/browser/render_check.mjs REPORT.html [--screenshot OUT.png] [--pdf OUT.pdf]
//        [--print-screenshot OUT.png] [--width 1280] [--height 900] [--full]
//
// Prints one JSON object: console errors and page errors, every request the page tried to make
// besides its own file (a self-contained report makes none; they are all blocked), the figures
// (each <figure class="plot">: id, rendered size, whether it holds an SVG, how many drawn
// elements), the tables and the page title. --pdf prints it on A4 with the print stylesheet;
// --print-screenshot takes a screenshot in print media at A4 width.
import { mkdtempSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { join, resolve } from "node:path";
import { pathToFileURL } from "node:url";
import puppeteer from "puppeteer-core";

const args = process.argv.slice(2);
const opt = (name) => {
  const i = args.indexOf(name);
  return i >= 0 ? args[i + 1] : undefined;
};
const file = args[0];
if (!file || file.startsWith("--")) {
  console.error("usage: render_check.mjs REPORT.html [--screenshot OUT.png] [--pdf OUT.pdf] [--print-screenshot OUT.png]");
  process.exit(2);
}
const url = pathToFileURL(resolve(file)).href;
const profile = mkdtempSync(join(tmpdir(), "limbd-chromium-"));
const browser = await puppeteer.launch({
  executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
  headless: true,
  args: [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    `--user-data-dir=${profile}`,
  ],
});
const result = { url, console_errors: [], page_errors: [], requests: [] };
try {
  const page = await browser.newPage();
  await page.setViewport({
    width: Number(opt("--width") || 1280), height: Number(opt("--height") || 900), deviceScaleFactor: 1,
  });
  page.on("console", (m) => {
    if (m.type() === "error") result.console_errors.push(m.text());
  });
  page.on("pageerror", (e) => result.page_errors.push(String(e)));
  await page.setRequestInterception(true);
  page.on("request", (r) => {
    if (r.url() === url || r.url().startsWith("data:")) return r.continue();
    result.requests.push(r.url());
    return r.abort();
  });
  await page.goto(url, { waitUntil: "load", timeout: 60000 });
  Object.assign(result, await page.evaluate(() => ({
    title: document.title,
    figures: [...document.querySelectorAll("figure.plot")].map((f) => {
      const svg = f.querySelector("svg");
      const box = (svg || f).getBoundingClientRect();
      return {
        id: f.id,
        svg: !!svg,
        width: Math.round(box.width),
        height: Math.round(box.height),
        drawn: svg ? svg.querySelectorAll("path, use, rect, polyline, line").length : 0,
        caption: (f.querySelector("figcaption") || {}).textContent || "",
      };
    }),
    notes: [...document.querySelectorAll("p.note[id]")].map((p) => ({ id: p.id, text: p.textContent })),
    tables: [...document.querySelectorAll("table")].map((t) => ({
      class: t.className, rows: t.querySelectorAll("tbody tr").length,
    })),
    text: document.body.innerText,
    overflow_x: document.documentElement.scrollWidth > window.innerWidth,
  })));
  if (opt("--screenshot")) {
    await page.screenshot({ path: opt("--screenshot"), fullPage: args.includes("--full") });
  }
  if (opt("--pdf")) {
    await page.pdf({ path: opt("--pdf"), format: "A4", printBackground: true, preferCSSPageSize: true });
  }
  if (opt("--print-screenshot")) {
    await page.emulateMediaType("print");
    await page.setViewport({ width: 718, height: 1040, deviceScaleFactor: 1 }); // A4 minus margins at 96 dpi
    await page.screenshot({ path: opt("--print-screenshot"), fullPage: false });
  }
} finally {
  await browser.close();
  rmSync(profile, { recursive: true, force: true });
}
console.log(JSON.stringify(result));
