// The 3DCrypt browser viewer. The key file is read here and handed to the
// WebAssembly module (crypt3d-viewer), which signs each request, makes the
// render request and decrypts the image; no key is kept in storage,
// cookies or URLs, and the module's copy is zeroized when it is freed
// after each action. This script only talks to its own origin (the
// private cloud's viewer listener), as the page's security policy enforces.
import init, { Viewer } from '/pkg/crypt3d_viewer.js';

const $ = (id) => document.getElementById(id);
const query = new URLSearchParams(location.search);
const decoder = new TextDecoder();
let volumes = [];
let busy = false;
let lastName = 'image';

class Plain extends Error {}
// A decryption worker could not start or run: decrypt in the page instead.
class NoWorker extends Error {}

function say(text, error = false) {
  $('status').textContent = text;
  $('status').classList.toggle('error', error);
}

function progress(done, total) {
  const p = $('progress');
  p.hidden = !(total > 0);
  if (total > 0) { p.max = total; p.value = done; }
}

const ready = init({ module_or_path: '/pkg/crypt3d_viewer_bg.wasm' });

// A Viewer over the key file chosen now, freed (its secrets zeroized)
// after `work`, whatever happens.
async function withKey(work) {
  await ready;
  const file = $('key-file').files[0];
  if (!file) throw new Plain('Load your key file (viewer.3dk) first.');
  const bytes = new Uint8Array(await file.arrayBuffer());
  let viewer;
  try {
    viewer = new Viewer(bytes);
  } catch (e) {
    throw new Plain(`That key file cannot be used: ${e.message}.`);
  } finally {
    bytes.fill(0);
  }
  try {
    return await work(viewer);
  } finally {
    viewer.free();
  }
}

function explain(status, reason) {
  if (status === 403 && /not enrolled|revoked/.test(reason)) {
    return `Refused: you are not enrolled with this deployment, or your access was revoked (${reason}).`;
  }
  if (status === 403) return `Not allowed: ${reason}.`;
  if (status === 401) return `The clouds did not accept this key file's signature: ${reason}.`;
  if (status === 404) return `Not found: ${reason}.`;
  if (status === 502) return `${reason}.`;
  if (status === 410) return 'The image was deleted (results are kept for a while only); render again.';
  return `The server refused (${status}): ${reason}.`;
}

// One signed request to `audience` (public or private) through this
// origin: the bytes of the answer, or a Plain error.
async function call(viewer, audience, method, path, body = new Uint8Array(0)) {
  const time = Math.floor(Date.now() / 1000);
  const headers = {
    'x-3dcrypt-cert': viewer.cert_hex(),
    'x-3dcrypt-time': String(time),
    'x-3dcrypt-signature': viewer.sign(audience, method, path, time, body),
  };
  let resp;
  try {
    resp = await fetch(`/api/${audience}${path}`, {
      method, headers, body: method === 'GET' ? undefined : body,
      cache: 'no-store', credentials: 'omit', referrerPolicy: 'no-referrer',
    });
  } catch {
    throw new Plain('The server cannot be reached: check the network, or ask whether the private cloud is running.');
  }
  const bytes = new Uint8Array(await resp.arrayBuffer());
  if (!resp.ok) {
    let reason = '';
    try { reason = JSON.parse(decoder.decode(bytes)).error || ''; } catch { reason = resp.statusText; }
    throw new Plain(explain(resp.status, reason));
  }
  return bytes;
}

const json = (bytes) => JSON.parse(decoder.decode(bytes));

async function loadVolumes() {
  const list = await withKey(async (viewer) => {
    const user = viewer.user();
    say(`Signing in as ${user}…`);
    const v = json(await call(viewer, 'public', 'GET', '/v1/volumes'));
    return { user, volumes: v.volumes || [] };
  });
  volumes = list.volumes;
  const select = $('volume');
  select.replaceChildren();
  for (const v of volumes) {
    const o = document.createElement('option');
    o.value = v.name;
    o.textContent = `${v.name} (${v.dims.join('×')}, ${v.layout === 'per-voxel' ? 'per-voxel' : 'shared-e1'})`;
    select.append(o);
  }
  select.disabled = volumes.length === 0;
  $('render').disabled = volumes.length === 0;
  say(volumes.length === 0
    ? `${list.user} may render no volume yet: ask its owner to allow you.`
    : `Signed in as ${list.user}: ${volumes.length} volume${volumes.length > 1 ? 's' : ''} you may render. Choose a view and press Render.`);
}

async function render() {
  const vol = volumes.find((v) => v.name === $('volume').value);
  if (!vol) throw new Plain('Choose a volume first.');
  const view = $('view').value;
  const azimuth = Number($('azimuth').value);
  const elevation = Number($('elevation').value);
  const size = Number($('size').value);
  const rgba = await withKey(async (viewer) => {
    const seed = crypto.getRandomValues(new Uint8Array(32));
    let request;
    try {
      request = viewer.request(view, azimuth, elevation, size, Uint32Array.from(vol.dims),
        Float32Array.from(vol.spacing), vol.orientation ?? undefined, vol.layout === 'per-voxel', seed);
    } catch (e) {
      throw new Plain(`${e.message}.`);
    }
    say('Asking the public cloud to render…');
    const job = json(await call(viewer, 'public', 'POST', `/v1/volumes/${encodeURIComponent(vol.name)}/render`, request)).job;
    let state = '';
    let done = 0;
    for (;;) {
      const j = json(await call(viewer, 'public', 'GET', `/v1/jobs/${job}?after=${state}&done=${done}&wait_ms=1000`));
      state = j.state; done = j.done || 0;
      if (state === 'queued') { say('Waiting for a render slot at the public cloud…'); progress(0, 0); }
      else if (state === 'rendering' || state === 'streaming') {
        say(`The clouds are rendering on encrypted data: ${done} of ${j.total} rays.`); progress(done, j.total);
      } else if (state === 'rendered' || state === 'sending') {
        const p = json(await call(viewer, 'private', 'GET', `/v1/jobs/${job}`));
        say(`The private cloud is finishing the image: ${p.done || 0} of ${p.total || 0}.`); progress(p.done || 0, p.total || 0);
      } else if (state === 'finished') break;
      else if (state === 'failed') throw new Plain(`The render failed: ${j.error || 'no reason given'}.`);
      else if (state === 'expired') throw new Plain(explain(410, ''));
      else throw new Plain(`The public cloud reports an unknown state (${state}).`);
    }
    progress(0, 0);
    say('Fetching the encrypted image…');
    const image = await call(viewer, 'private', 'GET', `/v1/images/${job}`);
    const pixels = viewer.needs_pixels() ? await call(viewer, 'public', 'GET', `/v1/jobs/${job}/pixels`) : undefined;
    say('Decrypting in this page…');
    const t0 = performance.now();
    let out, workers;
    try {
      // Checked against the request before anything is decrypted; only
      // this viewer's pending request puts the pixels in place.
      const n = viewer.check(image, pixels);
      const all = await decryptAll(viewer, image, pixels, n, viewer.needs_pixels() || vol.layout === 'per-voxel');
      workers = all.workers;
      out = viewer.assemble(all.rgba);
    } catch (e) {
      if (e instanceof Plain) throw e;
      throw new Plain(`${e.message}.`);
    }
    progress(0, 0);
    const ms = performance.now() - t0;
    document.body.dataset.decryptMs = ms.toFixed(1);
    document.body.dataset.decryptWorkers = String(workers);
    return { out, ms, workers };
  });
  const canvas = $('image');
  canvas.width = size; canvas.height = size;
  canvas.getContext('2d').putImageData(new ImageData(new Uint8ClampedArray(rgba.out.buffer, rgba.out.byteOffset, rgba.out.length), size, size), 0, 0);
  lastName = `${vol.name}-${view}-${azimuth}-${elevation}-${size}`;
  $('download').disabled = false;
  say(`${vol.name}, ${view} view (azimuth ${azimuth}°, elevation ${elevation}°), ${size}×${size}, decrypted in this page in ${rgba.ms.toFixed(0)} ms (${rgba.workers ? `${rgba.workers} worker${rgba.workers > 1 ? 's' : ''}` : 'one thread'}): done`);
}

// How many workers decrypt: one per core (at most 8), none where the
// browser has no workers, or what the address asks (?workers=N; 0: in the
// page itself, one thread); never more than a worker per 64 pixels. By
// default a shared-layout image below 128² decrypts in the page: its
// pixels take microseconds each, less than a worker takes to start.
function workerCount(n, perVoxel) {
  if (typeof Worker === 'undefined') return 0;
  const asked = query.has('workers') ? Number(query.get('workers')) : NaN;
  let k;
  if (Number.isInteger(asked) && asked >= 0) k = Math.min(asked, 16);
  else if (!perVoxel && n < 128 * 128) k = 0;
  else k = Math.min(navigator.hardwareConcurrency || 1, 8);
  return Math.min(k, Math.ceil(n / 64));
}

// Steps of a range of pixels, for progress: a per-voxel pixel is a full
// exponentiation, so its range goes in eight steps (each step reads the
// image again); a shared-layout range is fast, one step.
const stepOf = (len, perVoxel) => (perVoxel ? Math.max(64, Math.ceil(len / 8)) : Math.max(1, len));

// The image's n pixels decrypted, in the image's order, in k workers
// (each a contiguous range, with its own copy of the key file), progress
// counted by `tick`.
async function inWorkers(k, image, pixels, n, perVoxel, tick) {
  const file = $('key-file').files[0];
  if (!file) throw new Plain('Load your key file (viewer.3dk) first.');
  const per = Math.ceil(n / k);
  const workers = [];
  const jobs = [];
  try {
    for (let start = 0; start < n; start += per) {
      const end = Math.min(n, start + per);
      const key = new Uint8Array(await file.arrayBuffer());
      let w;
      try {
        w = new Worker('/decrypt-worker.js', { type: 'module' });
      } catch (e) {
        key.fill(0);
        throw new NoWorker(e.message);
      }
      workers.push(w);
      jobs.push(new Promise((resolve, reject) => {
        w.onmessage = ({ data }) => {
          if (data.progress) tick(data.progress);
          else if (data.rgba) resolve({ start, rgba: data.rgba });
          else reject(new Plain(`${data.error || 'a decryption worker failed'}.`));
        };
        w.onerror = (e) => {
          e.preventDefault();
          reject(new NoWorker(e.message || 'a decryption worker did not start'));
        };
      }));
      w.postMessage({ key, image, pixels, start, end, step: stepOf(end - start, perVoxel) }, [key.buffer]);
    }
    const out = new Uint8Array(n * 4);
    for (const p of await Promise.all(jobs)) out.set(p.rgba, p.start * 4);
    return out;
  } finally {
    for (const w of workers) w.terminate();
  }
}

// The image's n pixels decrypted in the image's order, with progress: in
// workers (workerCount), or in this page in steps where there are none or
// they cannot run. Returns the RGBA bytes and how many workers did it.
async function decryptAll(viewer, image, pixels, n, perVoxel) {
  let done = 0;
  let t0 = performance.now();
  const tick = (c) => {
    done += c;
    progress(done, n);
    // What is left at the pace so far, once there is a pace to go by.
    const ms = performance.now() - t0;
    const left = done < n && ms > 2000 ? (ms / done) * (n - done) : 0;
    const eta = left >= 90000 ? `, about ${Math.round(left / 60000)} min left`
      : left >= 1000 ? `, about ${Math.round(left / 1000)} s left` : '';
    say(`Decrypting in this page: ${done} of ${n} pixels${eta}…`);
  };
  const k = workerCount(n, perVoxel);
  if (k > 0) {
    try {
      return { rgba: await inWorkers(k, image, pixels, n, perVoxel, tick), workers: Math.ceil(n / Math.ceil(n / k)) };
    } catch (e) {
      if (!(e instanceof NoWorker)) throw e;
      done = 0;
      t0 = performance.now();
    }
  }
  const out = new Uint8Array(n * 4);
  const step = stepOf(n, perVoxel);
  for (let at = 0; at < n; at += step) {
    const to = Math.min(n, at + step);
    out.set(viewer.decrypt_part(image, pixels, at, to), at * 4);
    tick(to - at);
    // Let the page draw the progress between steps.
    await new Promise((r) => setTimeout(r, 0));
  }
  return { rgba: out, workers: 0 };
}

async function guarded(work) {
  if (busy) return;
  busy = true;
  $('render').disabled = true;
  try {
    await work();
  } catch (e) {
    progress(0, 0);
    say(e instanceof Plain ? e.message : `Something went wrong in the page: ${e.message || e}`, true);
  } finally {
    busy = false;
    $('render').disabled = volumes.length === 0;
  }
}

for (const id of ['azimuth', 'elevation']) {
  $(id).addEventListener('input', () => { $(`${id}-value`).textContent = `${$(id).value}°`; });
}
// Defaults from the address (not secret): ?size=&view=&azimuth=&elevation=
// A size the list lacks (a whole number of pixels) is added to it.
const asked = Number(query.get('size'));
if (Number.isInteger(asked) && asked > 0 && ![...$('size').options].some((o) => Number(o.value) === asked)) {
  $('size').add(new Option(`${asked} × ${asked}`, String(asked)));
}
for (const id of ['size', 'view', 'azimuth', 'elevation']) {
  if (query.has(id)) { $(id).value = query.get(id); $(id).dispatchEvent(new Event('input')); }
}
$('key-file').addEventListener('change', () => guarded(loadVolumes));
$('render').addEventListener('click', () => guarded(render));
$('download').addEventListener('click', () => {
  $('image').toBlob((blob) => {
    const a = document.createElement('a');
    a.href = URL.createObjectURL(blob);
    a.download = `${lastName}.png`;
    a.click();
    setTimeout(() => URL.revokeObjectURL(a.href), 10000);
  }, 'image/png');
});
ready.then(() => say('Load your key file (viewer.3dk) to begin.'),
  (e) => say(`This browser cannot run the viewer's WebAssembly: ${e.message || e}`, true));
