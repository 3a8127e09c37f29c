// The README's main command as a new user's first run meets it: `relight demo` with an empty cache
// serves the wavelet mode as soon as that bake is done and bakes the scene's other modes while it
// serves. The page says which modes are baking, lets the user light the scene meanwhile, and
// offers each mode when its bake lands, without losing the view or the lighting. Screenshots go
// to e2e/artifacts/.

import { mkdirSync } from "node:fs";
import { join } from "node:path";
import { chromium, type Browser, type Page } from "playwright-core";
import { afterAll, beforeAll, describe, expect, test } from "vitest";
import { difference, nextFrame, openPage, pixels, setRange, shown } from "./page";
import { startDemo, type RunningServer } from "./server";

const artifacts = join(import.meta.dirname, "artifacts");
let demo: RunningServer & { output(): string };
let browser: Browser;

/// Every mode the demo bakes, in the order the scene lists them once all have joined.
const ALL_MODES = ["wavelet", "triple", "sh", "inout"];

beforeAll(async () => {
  mkdirSync(artifacts, { recursive: true });
  browser = await chromium.launch({
    executablePath: process.env.CHROMIUM ?? "/usr/bin/chromium",
    args: ["--headless", "--no-sandbox", "--disable-gpu"],
  });
  demo = await startDemo();
}, 300_000);

afterAll(async () => {
  await browser?.close();
  await demo?.stop();
});

/// The modes the page offers, and those it was told are baking.
async function modes(page: Page): Promise<{ offered: string[]; pending: string[] }> {
  const offered = await page.locator("#mode option").allTextContents();
  const pending = await page.evaluate(
    () =>
      (window as unknown as { relight: { state: { scene: { pending_modes?: string[] } } } }).relight.state.scene
        .pending_modes ?? [],
  );
  return { offered, pending };
}

describe("the demo's first run", () => {
  test("serves the wavelet mode at once, and each mode joins the open page when its bake lands", async () => {
    const page = await openPage(browser, demo.url + "/");
    // Served before the other bakes are done: at least the triple mode (baked first) is pending.
    const early = await modes(page);
    expect(early.offered[0]).toBe("wavelet");
    expect(early.pending.length).toBeGreaterThan(0);
    expect([...early.offered, ...early.pending].sort()).toEqual([...ALL_MODES].sort());
    expect(early.offered.filter((m) => early.pending.includes(m))).toEqual([]);
    expect(await page.textContent("#materials")).toContain(`Baking ${early.pending.join(", ")}`);
    await page.screenshot({ path: join(artifacts, "demo-baking.png") });

    // The user lights the scene while the bakes run: a turn of the environment and an exposure.
    let n = await shown(page);
    await setRange(page, "rotation", -45);
    await nextFrame(page, n);
    n = await shown(page);
    await setRange(page, "exposure", 0.5);
    await nextFrame(page, n);
    const lit = await pixels(page);
    const hash = await page.evaluate(() => location.hash);

    // Every mode joins (the page polls the scene and reopens it), and the note stops saying so.
    await page.waitForFunction(
      (all) => {
        const options = Array.from(document.querySelectorAll("#mode option")).map((o) => o.textContent);
        return options.join() === all.join() && !document.getElementById("materials")!.textContent!.includes("Baking");
      },
      ALL_MODES,
      { timeout: 280_000, polling: 500 },
    );
    expect(demo.output()).toContain("the demo scene has all its modes now");
    await nextFrame(page, 0);
    // The reopened scene keeps the view and the lighting: the same set-up in the URL and, in the
    // wavelet mode still, the same frame to the byte.
    expect(await page.evaluate(() => location.hash)).toBe(hash);
    expect(await page.inputValue("#mode")).toBe("wavelet");
    expect(await page.inputValue("#rotation")).toBe("-45");
    expect(await page.inputValue("#exposure")).toBe("0.5");
    expect(difference(lit, await pixels(page))).toBe(0);

    // Each mode that joined renders a frame of the scene, without an error.
    for (const mode of ALL_MODES.slice(1)) {
      n = await shown(page);
      await page.selectOption("#mode", mode);
      await nextFrame(page, n);
      expect(await page.inputValue("#mode")).toBe(mode);
      expect(await page.textContent("#error")).toBe("");
      expect(difference(lit, await pixels(page))).toBeGreaterThan(0);
      await page.screenshot({ path: join(artifacts, `demo-${mode}.png`) });
    }
    await page.close();
  }, 300_000);
});
