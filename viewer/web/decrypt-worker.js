// A decryption worker of the 3DCrypt viewer: the page hands it a copy of
// the key file, the encrypted image (and the public cloud's pixels) and a
// range of the image's pixels; it decrypts that range in steps, posting
// each step's count as progress, then the range's RGBA bytes (in the
// image's own, permuted order: only the page's pending request puts them
// in place). Its key copy is zeroized when read, and the module's when
// it is freed after each range. It fetches nothing but its own script
// and the WebAssembly, as the page's security policy enforces.
import init, { Viewer } from '/pkg/crypt3d_viewer.js';

const ready = init({ module_or_path: '/pkg/crypt3d_viewer_bg.wasm' });

self.onmessage = async ({ data }) => {
  const { key, image, pixels, start, end, step } = data;
  let viewer;
  try {
    await ready;
    viewer = new Viewer(key);
    const out = new Uint8Array((end - start) * 4);
    for (let at = start; at < end; at += step) {
      const to = Math.min(end, at + step);
      out.set(viewer.decrypt_part(image, pixels, at, to), (at - start) * 4);
      self.postMessage({ progress: to - at });
    }
    self.postMessage({ rgba: out }, [out.buffer]);
  } catch (e) {
    self.postMessage({ error: e.message || String(e) });
  } finally {
    key.fill(0);
    if (viewer) viewer.free();
  }
};
