// Drives the real Lichtblick web app in headless Chromium for tests/test_lichtblick_browser.py.
//
//   node drive.mjs --app WEB_DIR --chromium PATH [--modules DIR] [--port N] [--shots DIR]
//
// Serves WEB_DIR (the app's static build) on 127.0.0.1 with a chosen layout as the app's default
// (the index.html placeholder, as Lichtblick's own Docker image does) and serves log files with
// CORS and HTTP Range requests (the app reads an MCAP file's summary and chunks by range). One
// browser for the whole session; each page gets a browser context of its own (fresh storage, so
// the default layout applies). Commands are JSON lines on stdin, one JSON line answers each:
//
//   {"op": "layout", "name": N, "text": JSON}      a layout served at /app/N/ ("path": or a file)
//   {"op": "file", "name": N, "path": P}           a file served at /files/N
//   {"op": "open", "layout": N, "query": Q}        a new page at /app/N/?Q  -> {"page": id}
//   {"op": "wait_text", "page", "selector", "text", "timeout_s"}  until innerText has text
//   {"op": "click", "page", "selector"}            click the first element matching selector
//   {"op": "columns", "page", "selector"}          saturated pixels per column of canvases (and
//                                                  the id of the panel each is in)
//   {"op": "text", "page", "selector"}             innerText of every match -> {"texts": [...]}
//   {"op": "rects", "page", "selector"}            bounding boxes of every match
//   {"op": "shot", "page", "path", "clip"?}        PNG screenshot of the page (or a clip)
//   {"op": "eval", "page", "js"}                   the value of a JS expression in the page
//   {"op": "console", "page"}                      console errors / warnings and page errors
//   {"op": "sleep", "s": S} / {"op": "close", "page"} / {"op": "quit"}
//
// Prints {"ready": true, "port": N, "chromium": VERSION} first. An answer has "error" when the
// command failed (the session goes on). Exit status 2 on bad usage.

import { createRequire } from "node:module";
import fs from "node:fs";
import http from "node:http";
import path from "node:path";
import readline from "node:readline";
import { fileURLToPath } from "node:url";

const args = process.argv.slice(2);
const opt = (name, dflt) => {
  const i = args.indexOf(name);
  return i >= 0 ? args.splice(i, 2)[1] : dflt;
};
const here = path.dirname(fileURLToPath(import.meta.url));
const modules = opt("--modules", path.join(here, "node_modules"));
const app = opt("--app");
const chromium = opt("--chromium");
const port = Number(opt("--port", "0"));
if (!app || !chromium || args.length) {
  console.error("usage: node drive.mjs --app WEB_DIR --chromium PATH [--modules DIR] [--port N]");
  process.exit(2);
}
const require = createRequire(path.join(modules, "noop.js"));
const puppeteer = require("puppeteer-core");

const PLACEHOLDER = "/*LICHTBLICK_SUITE_DEFAULT_LAYOUT_PLACEHOLDER*/";
const TYPES = {
  ".html": "text/html; charset=utf-8", ".js": "text/javascript", ".wasm": "application/wasm",
  ".png": "image/png", ".ico": "image/x-icon", ".ttf": "font/ttf", ".woff2": "font/woff2",
  ".json": "application/json", ".css": "text/css",
};
const layouts = new Map();
const files = new Map();
const index = fs.readFileSync(path.join(app, "index.html"), "utf8");
if (!index.includes(PLACEHOLDER)) {
  console.error(`${app}/index.html has no default-layout placeholder ${PLACEHOLDER}`);
  process.exit(2);
}

function sendFile(req, res, file) {
  const size = fs.statSync(file).size;
  res.setHeader("Accept-Ranges", "bytes");
  res.setHeader("Content-Type", "application/octet-stream");
  const m = /^bytes=(\d*)-(\d*)$/.exec(req.headers.range ?? "");
  if (!m) {
    res.writeHead(200, { "Content-Length": size });
    fs.createReadStream(file).pipe(res);
    return;
  }
  let a = m[1] === "" ? size - Number(m[2]) : Number(m[1]);
  let b = m[1] === "" || m[2] === "" ? size - 1 : Math.min(Number(m[2]), size - 1);
  a = Math.max(0, a);
  if (a > b || a >= size) {
    res.writeHead(416, { "Content-Range": `bytes */${size}` });
    res.end();
    return;
  }
  res.writeHead(206, { "Content-Range": `bytes ${a}-${b}/${size}`, "Content-Length": b - a + 1 });
  fs.createReadStream(file, { start: a, end: b }).pipe(res);
}

const server = http.createServer((req, res) => {
  res.setHeader("Access-Control-Allow-Origin", "*");
  res.setHeader("Access-Control-Allow-Headers", "Range");
  res.setHeader("Access-Control-Expose-Headers", "Content-Range, Content-Length, Accept-Ranges");
  if (req.method === "OPTIONS") {
    res.writeHead(204);
    res.end();
    return;
  }
  const url = new URL(req.url, "http://127.0.0.1");
  const parts = url.pathname.split("/").filter(Boolean);
  if (parts[0] === "files" && files.has(parts[1])) {
    sendFile(req, res, files.get(parts[1]));
    return;
  }
  let name = null;
  if (parts[0] === "app" && layouts.has(parts[1])) {
    name = parts[1];
    parts.splice(0, 2);
  }
  const rel = parts.length ? parts.join("/") : "index.html";
  const file = path.join(app, path.normalize(rel));
  if (!file.startsWith(path.resolve(app)) || !fs.existsSync(file) || fs.statSync(file).isDirectory()) {
    res.writeHead(404);
    res.end();
    return;
  }
  const type = TYPES[path.extname(file)] ?? "application/octet-stream";
  if (rel === "index.html") {
    const body = index.replace(PLACEHOLDER, name ? layouts.get(name) : "");
    res.writeHead(200, { "Content-Type": type, "Cache-Control": "no-store" });
    res.end(body);
    return;
  }
  res.writeHead(200, { "Content-Type": type });
  fs.createReadStream(file).pipe(res);
});
await new Promise((resolve) => server.listen(port, "127.0.0.1", resolve));
const base = `http://127.0.0.1:${server.address().port}`;

const browser = await puppeteer.launch({
  executablePath: chromium,
  headless: true,
  args: [
    "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist", "--disable-dev-shm-usage", "--window-size=1600,1000",
  ],
  defaultViewport: { width: 1600, height: 1000 },
});
const pages = new Map();
let nextPage = 1;

async function page(id) {
  const p = pages.get(id);
  if (!p) throw new Error(`no page ${id}`);
  return p;
}

const ops = {
  async layout({ name, text, path: file }) {
    const body = text ?? fs.readFileSync(file, "utf8");
    JSON.parse(body);
    layouts.set(name, body);
    return { url: `${base}/app/${name}/` };
  },
  async file({ name, path: file }) {
    fs.statSync(file);
    files.set(name, path.resolve(file));
    return { url: `${base}/files/${name}` };
  },
  async open({ layout, query }) {
    const context = await browser.createBrowserContext();
    const pg = await context.newPage();
    const log = { console: [], pageerrors: [] };
    pg.on("console", (m) => {
      if (m.type() === "error" || m.type() === "warn") {
        log.console.push({ type: m.type(), text: m.text().slice(0, 500) });
      }
    });
    pg.on("pageerror", (e) => log.pageerrors.push(String(e.message ?? e).slice(0, 500)));
    const id = nextPage++;
    pages.set(id, { pg, context, log });
    await pg.goto(`${base}/app/${layout}/?${query ?? ""}`, { waitUntil: "load", timeout: 60000 });
    return { page: id };
  },
  async wait_text({ page: id, selector, text, timeout_s }) {
    const { pg } = await page(id);
    await pg.waitForFunction(
      (sel, want) => [...document.querySelectorAll(sel)].some((e) => e.innerText.includes(want)),
      { timeout: (timeout_s ?? 30) * 1000, polling: 250 },
      selector ?? "body",
      text,
    );
    return {};
  },
  async click({ page: id, selector, timeout_s }) {
    // a DOM click in the page (one round trip: a busy page answers slowly)
    const { pg } = await page(id);
    await pg.waitForFunction(
      (sel) => {
        const el = document.querySelector(sel);
        if (el) el.dispatchEvent(new MouseEvent("click", { bubbles: true, cancelable: true }));
        return el != null;
      },
      { timeout: (timeout_s ?? 30) * 1000, polling: 250 },
      selector,
    );
    return {};
  },
  async columns({ page: id, selector }) {
    // per pixel column of each canvas matching selector: how many of its pixels are of a
    // saturated colour (max - min of R, G, B > 80: a plot's series, not its grey axes)
    const { pg } = await page(id);
    const out = await pg.$$eval(selector, (els) =>
      els.map((c) => {
        const panel = c.closest("[data-testid^='panel-mouseenter-container ']");
        const o = document.createElement("canvas");
        o.width = c.width;
        o.height = c.height;
        const ctx = o.getContext("2d");
        ctx.drawImage(c, 0, 0);
        const d = ctx.getImageData(0, 0, o.width, o.height).data;
        const cols = new Array(o.width).fill(0);
        for (let i = 0; i < d.length; i += 4) {
          const hi = Math.max(d[i], d[i + 1], d[i + 2]);
          const lo = Math.min(d[i], d[i + 1], d[i + 2]);
          if (hi - lo > 80) cols[(i / 4) % o.width]++;
        }
        const id = panel ? panel.dataset.testid.slice("panel-mouseenter-container ".length) : "";
        return { panel: id, width: o.width, height: o.height, columns: cols };
      }),
    );
    return { canvases: out };
  },
  async text({ page: id, selector }) {
    const { pg } = await page(id);
    const texts = await pg.$$eval(selector ?? "body", (els) => els.map((e) => e.innerText));
    return { texts };
  },
  async rects({ page: id, selector }) {
    const { pg } = await page(id);
    const rects = await pg.$$eval(selector, (els) =>
      els.map((e) => {
        const r = e.getBoundingClientRect();
        return { x: r.x, y: r.y, width: r.width, height: r.height };
      }),
    );
    return { rects };
  },
  async shot({ page: id, path: file, clip }) {
    const { pg } = await page(id);
    await pg.screenshot({ path: file, ...(clip ? { clip } : {}) });
    return { path: file };
  },
  async eval({ page: id, js }) {
    const { pg } = await page(id);
    return { value: await pg.evaluate(js) };
  },
  async sleep({ s }) {
    await new Promise((resolve) => setTimeout(resolve, (s ?? 1) * 1000));
    return {};
  },
  async console({ page: id }) {
    const { log } = await page(id);
    return log;
  },
  async close({ page: id }) {
    const { context } = await page(id);
    pages.delete(id);
    await context.close();
    return {};
  },
};

console.log(JSON.stringify({ ready: true, port: server.address().port, chromium: await browser.version() }));
const rl = readline.createInterface({ input: process.stdin });
for await (const line of rl) {
  if (!line.trim()) continue;
  let cmd;
  try {
    cmd = JSON.parse(line);
  } catch {
    console.log(JSON.stringify({ error: `not a JSON command: ${line.slice(0, 80)}` }));
    continue;
  }
  if (cmd.op === "quit") {
    console.log(JSON.stringify({}));
    break;
  }
  const fn = ops[cmd.op];
  let out;
  try {
    out = fn ? await fn(cmd) : { error: `unknown op ${JSON.stringify(cmd.op)}` };
  } catch (e) {
    out = { error: String(e.message ?? e).split("\n")[0] };
  }
  console.log(JSON.stringify(out));
}
// Chromium can take long to shut down on a loaded machine: 5 s, then it is killed
await Promise.race([browser.close(), new Promise((resolve) => setTimeout(resolve, 5000))]);
browser.process()?.kill("SIGKILL");
server.close();
process.exit(0);
