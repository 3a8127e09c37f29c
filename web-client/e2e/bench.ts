// `npm run bench`: time from a lighting edit (an environment rotation, as a drag makes them) to the
// updated frame on screen, in headless Chromium against the real server, at 512² and 1024²; and the
// bytes each edit sends. Two rhythms: one edit after each frame (a slow drag) and one edit every
// 16 ms (a fast drag, which the client coalesces: at most one update ahead of the frames). Two
// modes: the wavelet mode (Haar deltas) and the SH mode (the browser's SH coefficients, turned by
// the SH rotation, sent whole).

import { chromium } from "playwright-core";
import { startServer } from "./server";

const quantile = (v: number[], q: number) => {
  const s = [...v].sort((a, b) => a - b);
  return s[Math.min(s.length - 1, Math.floor(q * s.length))]!;
};

const server = await startServer();
// The server builds its BRDF families in the background at start: wait, so they do not share the
// cores with the frames timed.
for (;;) {
  const text = await (await fetch(`${server.url}/metrics`)).text();
  if (/^relight_brdf_families_warming 0$/m.test(text)) {
    break;
  }
  await new Promise((r) => setTimeout(r, 250));
}
const browser = await chromium.launch({ executablePath: process.env.CHROMIUM ?? "/usr/bin/chromium", args: ["--headless", "--no-sandbox", "--disable-gpu"] });
console.log("| mode | frame | rhythm | edits | frames | edit to frame, median ms | p95 ms | bytes per edit, median |");
console.log("|---|---|---|---|---|---|---|---|");
try {
  for (const [mode, size, rhythm] of (["wavelet", "sh"] as const).flatMap((m) =>
    [512, 1024].flatMap((s) => (["after each frame", "every 16 ms"] as const).map((r) => [m, s, r] as const)),
  )) {
    {
      const page = await browser.newPage({ viewport: { width: 1400, height: 900 } });
      await page.goto(`${server.url}/?frame=${size}x${size}`);
      const settled = () =>
        page.waitForFunction(() => {
          const r = (window as any).relight;
          return r && Number(document.getElementById("frame")!.dataset.shown ?? 0) > 0 && !r.state.lightingDirty && r.session.lastReflected === r.session.lastSent;
        }, null, { timeout: 60_000 });
      await settled();
      if (mode === "sh") {
        await page.selectOption("#mode", "sh");
        await page.waitForFunction(() => (window as any).relight.state.shResult !== null, null, { timeout: 60_000 });
        await settled();
      }
      await page.evaluate(() => {
        const r = (window as any).relight;
        r.state.latencies.length = 0;
        r.state.updateBytes.length = 0;
      });
      const edits = 40;
      const start = Number(await page.evaluate(() => document.getElementById("frame")!.dataset.shown));
      for (let k = 1; k <= edits; k++) {
        await page.evaluate((deg) => {
          const input = document.getElementById("rotation") as HTMLInputElement;
          input.value = String(deg);
          input.dispatchEvent(new Event("input"));
        }, -180 + 3 * k);
        if (rhythm === "after each frame") {
          await settled();
        } else {
          await page.waitForTimeout(16);
        }
      }
      await settled();
      const { latencies, bytes, shown } = await page.evaluate(() => {
        const r = (window as any).relight;
        return { latencies: r.state.latencies as number[], bytes: r.state.updateBytes as number[], shown: Number(document.getElementById("frame")!.dataset.shown) };
      });
      console.log(`| ${mode} | ${size}² | ${rhythm} | ${edits} | ${shown - start} | ${quantile(latencies, 0.5).toFixed(0)} | ${quantile(latencies, 0.95).toFixed(0)} | ${quantile(bytes, 0.5)} |`);
      await page.close();
    }
  }
} finally {
  await browser.close();
  await server.stop();
}
