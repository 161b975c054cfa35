// The browser viewer, end to end in a real browser: `3dcrypt demo
// --services --viewer` sets up the deployment; Debian's Chromium, driven
// by playwright-core, loads the page, loads bob's key file, renders the
// demo volume and the canvas is compared pixel for pixel with the CLI's
// decryption of the same view, decrypted as the page chooses (Web
// Workers, one per core, or the page itself) and again the other way
// (?workers=N); a file that is not a key
// file is refused in words; then bob is revoked and the page shows the
// refusal.
//
// Environment: CRYPT3D_BIN (default target/debug/3dcrypt), CHROMIUM
// (default /usr/bin/chromium), SIZE (image side, default 64), DEMO_ARGS
// (more demo flags), RESULT (a file to write the measured decryption
// time to, as JSON).
import { chromium } from 'playwright-core';
import { spawn, execSync } from 'node:child_process';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import zlib from 'node:zlib';

const bin = process.env.CRYPT3D_BIN || 'target/debug/3dcrypt';
const size = Number(process.env.SIZE || '64');
const extra = (process.env.DEMO_ARGS || '').split(' ').filter(Boolean);
const work = fs.mkdtempSync(path.join(os.tmpdir(), 'crypt3d-viewer-'));
const out = path.join(work, 'demo');

function fail(msg) {
  console.error(`FAIL: ${msg}`);
  process.exitCode = 1;
  throw new Error(msg);
}

// A PNG's pixels (8-bit RGB or RGBA, not interlaced) as RGBA.
function decodePng(buf) {
  if (buf.readUInt32BE(0) !== 0x89504e47) fail('expected image is not a PNG');
  let off = 8, width = 0, height = 0, type = 0;
  const idat = [];
  while (off < buf.length) {
    const len = buf.readUInt32BE(off);
    const kind = buf.toString('latin1', off + 4, off + 8);
    const data = buf.subarray(off + 8, off + 8 + len);
    if (kind === 'IHDR') {
      width = data.readUInt32BE(0); height = data.readUInt32BE(4);
      if (data[8] !== 8 || data[12] !== 0) fail('expected PNG is not 8-bit, non-interlaced');
      type = data[9];
    } else if (kind === 'IDAT') idat.push(data);
    off += 12 + len;
  }
  const bpp = type === 2 ? 3 : type === 6 ? 4 : fail(`PNG colour type ${type}`);
  const raw = zlib.inflateSync(Buffer.concat(idat));
  const stride = width * bpp;
  const px = Buffer.alloc(height * stride);
  for (let y = 0; y < height; y++) {
    const f = raw[y * (stride + 1)];
    const line = raw.subarray(y * (stride + 1) + 1, (y + 1) * (stride + 1));
    for (let x = 0; x < stride; x++) {
      const a = x >= bpp ? px[y * stride + x - bpp] : 0;
      const b = y > 0 ? px[(y - 1) * stride + x] : 0;
      const c = x >= bpp && y > 0 ? px[(y - 1) * stride + x - bpp] : 0;
      let v = line[x];
      if (f === 1) v += a;
      else if (f === 2) v += b;
      else if (f === 3) v += (a + b) >> 1;
      else if (f === 4) {
        const p = a + b - c, pa = Math.abs(p - a), pb = Math.abs(p - b), pc = Math.abs(p - c);
        v += pa <= pb && pa <= pc ? a : pb <= pc ? b : c;
      } else if (f !== 0) fail(`PNG filter ${f}`);
      px[y * stride + x] = v & 255;
    }
  }
  const rgba = Buffer.alloc(width * height * 4);
  for (let i = 0; i < width * height; i++) {
    for (let k = 0; k < 3; k++) rgba[i * 4 + k] = px[i * bpp + k];
    rgba[i * 4 + 3] = bpp === 4 ? px[i * bpp + 3] : 255;
  }
  return { width, height, rgba };
}

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
const status = (page) => page.$eval('#status', (e) => ({ text: e.textContent, error: e.classList.contains('error') }));

async function waitStatus(page, ok, what, timeout) {
  const end = Date.now() + timeout;
  for (;;) {
    const s = await status(page);
    if (ok(s)) return s;
    if (s.error) fail(`${what}: the page says "${s.text}"`);
    if (Date.now() > end) fail(`${what}: timed out; the page says "${s.text}"`);
    await sleep(100);
  }
}

const demo = spawn(bin, ['--quiet', 'demo', '--services', '--viewer', '--out', out, '--image', String(size), ...extra],
  { stdio: ['ignore', 'inherit', 'inherit'], detached: true });
let demoExited = null;
demo.on('exit', (code, sig) => { demoExited = `${code ?? sig}`; });
let browser;
const leaks = [];
// Whatever happens to this script, the demo's process group (the demo and
// both servers) goes with it.
const stopDemo = (sig) => { try { process.kill(-demo.pid, sig); } catch { /* gone */ } };
process.on('exit', () => stopDemo('SIGKILL'));
try {
  const infoPath = path.join(out, 'viewer.json');
  for (let i = 0; !fs.existsSync(infoPath); i++) {
    if (demoExited !== null) fail(`the demo exited (${demoExited}) before writing viewer.json`);
    if (i > 6000) fail('no viewer.json after 10 minutes');
    await sleep(100);
  }
  const info = JSON.parse(fs.readFileSync(infoPath, 'utf8'));
  for (const k of ['url', 'key_file', 'expected', 'revoke']) if (!info[k]) fail(`viewer.json has no ${k}`);
  console.log(`viewer at ${info.url}`);

  browser = await chromium.launch({
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
    headless: true,
    args: ['--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
      '--disable-background-networking', '--disable-component-update', '--disable-sync'],
  });
  // The deployment's CA is its own: not one the browser trusts.
  const context = await browser.newContext({ ignoreHTTPSErrors: true });
  const page = await context.newPage();
  page.on('pageerror', (e) => console.error(`page error: ${e.message}`));
  // The signing key's private scalar (in the PKCS#8 ECPrivateKey:
  // INTEGER 1, then a 48-byte OCTET STRING) must never appear in a request.
  const keyHex = fs.readFileSync(info.key_file).toString('hex');
  const at = keyHex.indexOf('0201010430', keyHex.indexOf('06052b81040022'));
  if (at < 0) fail('no P-384 private key found in the key file');
  const scalar = keyHex.slice(at + 10, at + 10 + 96);
  page.on('request', (r) => {
    const blob = r.url() + JSON.stringify(r.headers()) + (r.postDataBuffer()?.toString('hex') ?? '');
    if (blob.includes(scalar)) leaks.push(r.url());
  });
  await page.goto(info.url);
  await waitStatus(page, (s) => s.text.includes('Load your key file'), 'loading the page', 30000);

  // Not a key file: refused in words.
  await page.setInputFiles('#key-file', info.expected);
  const wrong = await (async () => {
    for (let i = 0; i < 300; i++) { const s = await status(page); if (s.error) return s; await sleep(100); }
    fail('a PNG loaded as key file was not refused');
  })();
  if (!/key file cannot be used/.test(wrong.text)) fail(`wrong-key message: "${wrong.text}"`);
  console.log(`wrong key file: "${wrong.text}"`);

  const expected = decodePng(fs.readFileSync(info.expected));
  // Loads the key file, renders the demo volume and compares the canvas
  // with the CLI's image: the decryption's time and how many workers ran it.
  async function renderAndCompare(how) {
    await page.setInputFiles('#key-file', info.key_file);
    await waitStatus(page, (s) => s.text.startsWith('Signed in as bob'), 'loading the key file', 60000);
    const options = await page.$$eval('#volume option', (os) => os.map((o) => [o.value, o.textContent]));
    if (!options.some(([v, t]) => v === 'demo' && t.startsWith('demo ('))) {
      fail(`the demo volume is not listed: ${JSON.stringify(options)}`);
    }
    await page.selectOption('#volume', 'demo');
    const t0 = Date.now();
    await page.click('#render');
    const done = await waitStatus(page, (s) => s.text.endsWith('done'), 'rendering', 900000);
    console.log(`rendered in ${((Date.now() - t0) / 1000).toFixed(1)} s: "${done.text}"`);
    const shown = await page.$eval('#image', (c) => {
      const d = c.getContext('2d').getImageData(0, 0, c.width, c.height);
      return { width: c.width, height: c.height, data: Array.from(d.data) };
    });
    if (shown.width !== expected.width || shown.height !== expected.height) {
      fail(`canvas ${shown.width}×${shown.height}, expected ${expected.width}×${expected.height}`);
    }
    let differ = 0, lit = 0;
    for (let i = 0; i < expected.rgba.length; i += 4) {
      if ([0, 1, 2, 3].some((k) => shown.data[i + k] !== expected.rgba[i + k])) differ++;
      if (expected.rgba[i] || expected.rgba[i + 1] || expected.rgba[i + 2]) lit++;
    }
    if (lit === 0) fail('the expected image is black: nothing to compare');
    if (differ) fail(`${differ} of ${expected.rgba.length / 4} pixels differ from the CLI's decryption (${how})`);
    const { ms, workers } = await page.$eval('body', (b) => ({ ms: Number(b.dataset.decryptMs), workers: Number(b.dataset.decryptWorkers) }));
    console.log(`bit-exact (${how}): ${expected.rgba.length / 4} pixels (${lit} lit) equal the CLI's; decrypted in the page in ${ms} ms by ${workers} workers`);
    return { ms, workers };
  }

  // The page's own choice: a worker per core for the per-voxel layout and
  // large shared-layout images, the page itself for small shared ones.
  const perVoxel = extra.join(' ').includes('per-voxel');
  const first = await renderAndCompare('as the page chooses');
  const cores = await page.evaluate(() => navigator.hardwareConcurrency || 1);
  const want = perVoxel || size * size >= 128 * 128 ? Math.min(cores, 8, Math.ceil((size * size) / 64)) : 0;
  if (first.workers !== want) fail(`${first.workers} workers decrypted, ${want} expected for ${cores} cores`);
  if (process.env.RESULT) {
    fs.writeFileSync(process.env.RESULT, JSON.stringify({ image: size, decrypt_ms: first.ms, workers: first.workers,
      browser: browser.version(), cores: os.cpus().length }) + '\n');
  }

  // The download button gives the same picture as a PNG.
  const [download] = await Promise.all([page.waitForEvent('download'), page.click('#download')]);
  const saved = path.join(work, 'download.png');
  await download.saveAs(saved);
  const got = decodePng(fs.readFileSync(saved));
  if (got.width !== expected.width || !got.rgba.equals(expected.rgba)) fail('the downloaded PNG differs from the CLI\'s');
  console.log(`downloaded ${download.suggestedFilename()}: the CLI's pixels`);

  // Nothing of the key is kept by the page: no storage, no cookie, and no
  // request the page made carried more than the certificate and
  // signatures (checked on every request below).
  const kept = await page.evaluate(() => ({ local: localStorage.length, session: sessionStorage.length,
    cookie: document.cookie, url: location.href }));
  if (kept.local || kept.session || kept.cookie) fail(`the page stored something: ${JSON.stringify(kept)}`);
  if (leaks.length) fail(`requests carried the private key: ${leaks.join(', ')}`);
  if (process.env.SCREENSHOT) await page.screenshot({ path: process.env.SCREENSHOT, fullPage: true });

  // The other way, asked for in the address: in the page itself, one
  // thread (the fallback where workers cannot run), or two workers.
  const other = first.workers ? 0 : Math.min(2, Math.ceil((size * size) / 64));
  await page.goto(`${info.url}${info.url.includes('?') ? '&' : '?'}workers=${other}`);
  await waitStatus(page, (s) => s.text.includes('Load your key file'), 'loading the page again', 30000);
  const second = await renderAndCompare(other ? `in ${other} Web Workers` : 'in the page, one thread');
  if (second.workers !== other) fail(`?workers=${other} used ${second.workers} workers`);
  if (process.env.RESULT) {
    const r = JSON.parse(fs.readFileSync(process.env.RESULT, 'utf8'));
    fs.writeFileSync(process.env.RESULT, JSON.stringify({ ...r, [`workers_${other}_ms`]: second.ms }) + '\n');
  }

  // Revoked: the page shows the refusal.
  execSync(info.revoke, { stdio: 'inherit' });
  await page.click('#render');
  const refused = await (async () => {
    for (let i = 0; i < 600; i++) { const s = await status(page); if (s.error) return s; await sleep(100); }
    fail('the revoked user was not refused');
  })();
  if (!/revoked|not enrolled/.test(refused.text)) fail(`revocation message: "${refused.text}"`);
  console.log(`after revocation: "${refused.text}"`);

  // The servers gone: the page says so in words.
  demo.kill('SIGTERM');
  for (let i = 0; i < 200 && demoExited === null; i++) await sleep(50);
  if (demoExited === null) fail('the demo did not stop on SIGTERM');
  await page.click('#render');
  const gone = await (async () => {
    for (let i = 0; i < 300; i++) {
      const s = await status(page);
      if (s.error && s.text !== refused.text) return s;
      await sleep(100);
    }
    fail('no message once the servers stopped');
  })();
  if (!/cannot be reached/.test(gone.text)) fail(`unreachable message: "${gone.text}"`);
  console.log(`servers stopped: "${gone.text}"`);
  console.log('PASS');
} finally {
  if (browser) await browser.close();
  stopDemo('SIGTERM');
  for (let i = 0; i < 200 && demoExited === null; i++) await sleep(50);
  stopDemo('SIGKILL');
  fs.rmSync(work, { recursive: true, force: true });
}
