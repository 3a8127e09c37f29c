// The client in a real headless Chromium (Debian's, driven by playwright-core) against the real
// server. Screenshots go to e2e/artifacts/ (look at them).

import { mkdirSync, readFileSync } from "node:fs";
import { join, resolve } from "node:path";
import { chromium, type Browser, type Page } from "playwright-core";
import { afterAll, beforeAll, describe, expect, test } from "vitest";
import { detail, difference, luminance, nextFrame, openPage, pixels, setRange, shown, warmth } from "./page";
import { startServer, type RunningServer } from "./server";

const artifacts = join(import.meta.dirname, "artifacts");
let server: RunningServer;
let browser: Browser;

beforeAll(async () => {
  mkdirSync(artifacts, { recursive: true });
  server = await startServer();
  browser = await chromium.launch({
    executablePath: process.env.CHROMIUM ?? "/usr/bin/chromium",
    args: ["--headless", "--no-sandbox", "--disable-gpu"],
  });
}, 120_000);

afterAll(async () => {
  await browser?.close();
  await server?.stop();
});

async function open(url = server.url + "/"): Promise<Page> {
  return openPage(browser, url);
}

describe("the browser client", () => {
  test("loads, lists the scene and shows a frame of it", async () => {
    const page = await open();
    const p = await pixels(page);
    expect(p.width).toBeGreaterThan(400);
    expect(luminance(p)).toBeGreaterThan(10);
    expect(await page.textContent("#status")).toMatch(/connected/);
    expect(await page.textContent("#approximation")).toMatch(/200 of 1536 coefficients/);
    await page.screenshot({ path: join(artifacts, "loaded.png") });
    await page.close();
  }, 90_000);

  test("rotating the environment changes the frame", async () => {
    const page = await open();
    const before = await pixels(page);
    const n = await shown(page);
    await setRange(page, "rotation", 120);
    await nextFrame(page, n);
    const after = await pixels(page);
    expect(difference(before, after)).toBeGreaterThan(2);
    await page.screenshot({ path: join(artifacts, "rotated.png") });
    await page.close();
  }, 90_000);

  test("a light painted on the panorama brightens the frame", async () => {
    const page = await open();
    const count = await shown(page);
    await page.selectOption("#environment", "");
    await nextFrame(page, count);
    const dark = await pixels(page);
    const n = await shown(page);
    // Straight above the scene (v near 0): shift-click on the panorama's top row.
    const box = (await page.locator("#panorama").boundingBox())!;
    await page.keyboard.down("Shift");
    await page.mouse.click(box.x + box.width * 0.5, box.y + box.height * 0.08);
    await page.keyboard.up("Shift");
    await nextFrame(page, n);
    const lit = await pixels(page);
    expect(await page.locator("#lights .light").count()).toBe(1);
    // The ground in front of the bunny, lit from above.
    expect(luminance(lit, 0.1, 0.8, 0.9, 0.95)).toBeGreaterThan(luminance(dark, 0.1, 0.8, 0.9, 0.95) + 20);
    await page.screenshot({ path: join(artifacts, "painted.png") });
    await page.close();
  }, 90_000);

  test("the term slider changes the reported error", async () => {
    const page = await open();
    const error = async () => Number((await page.textContent("#approximation"))!.match(/error ([\d.]+)%/)![1]);
    const at200 = await error();
    const n = await shown(page);
    await setRange(page, "terms", 1000);
    await nextFrame(page, n);
    expect(await page.textContent("#approximation")).toMatch(/1000 of 1536/);
    expect(await error()).toBeLessThan(at200);
    await page.close();
  }, 90_000);

  test("a dropped connection reconnects and renders again", async () => {
    const page = await open();
    const n = await shown(page);
    await page.evaluate(() => (window as unknown as { relight: { session: { dropForTest(): void } } }).relight.session.dropForTest());
    await page.waitForFunction(() => /connection lost|reconnecting/.test(document.getElementById("status")!.textContent ?? ""));
    await page.waitForFunction(() => /connected/.test(document.getElementById("status")!.textContent ?? ""), null, { timeout: 30_000 });
    await setRange(page, "rotation", 45);
    await nextFrame(page, n);
    expect(await page.textContent("#error")).toBe("");
    await page.close();
  }, 90_000);

  test("a glossy material swapped in renders in the triple mode", async () => {
    const page = await open();
    expect(await page.locator("#mode option").allTextContents()).toEqual(["wavelet", "triple", "sh", "inout"]);
    const diffuse = await pixels(page);
    const n = await shown(page);
    const clay = page.locator("#materials label", { hasText: "clay" });
    await clay.locator("select").selectOption("ggx");
    await nextFrame(page, n);
    expect(await page.inputValue("#mode")).toBe("triple");
    expect(await clay.locator("output").textContent()).toBe("alpha 0.05");
    expect(await page.textContent("#error")).toBe("");
    expect(difference(diffuse, await pixels(page))).toBeGreaterThan(2);
    await page.screenshot({ path: join(artifacts, "glossy.png") });
    await page.close();
  }, 120_000);

  test("a material's colour picker tints it", async () => {
    const page = await open();
    const clay = page.locator("#materials label", { hasText: "clay" });
    const picker = clay.locator("input[type=color]");
    expect(await picker.isDisabled()).toBe(true);
    let n = await shown(page);
    await clay.locator("select").selectOption("ggx");
    await nextFrame(page, n);
    expect(await picker.isDisabled()).toBe(false);
    const white = await pixels(page);
    n = await shown(page);
    // A gold: the conductor's specular colour, linear (1, 0.57, 0.14).
    await picker.evaluate((input) => {
      (input as HTMLInputElement).value = "#ffc868";
      input.dispatchEvent(new Event("input"));
    });
    await nextFrame(page, n);
    expect(await page.textContent("#error")).toBe("");
    expect(await page.textContent("#error-material")).toBe("");
    // The bunny, in the middle of the frame, turns warm; the grey floor in the corner stays.
    const gold = await pixels(page);
    await page.screenshot({ path: join(artifacts, "gold.png") });
    expect(warmth(gold, 0.4, 0.3, 0.6, 0.6) - warmth(white, 0.4, 0.3, 0.6, 0.6)).toBeGreaterThan(20);
    expect(Math.abs(warmth(gold, 0.85, 0.85, 1, 1) - warmth(white, 0.85, 0.85, 1, 1))).toBeLessThan(3);

    // Rough plastic's base is grey: no colour to pick.
    await clay.locator("select").selectOption("rough_plastic");
    expect(await picker.isDisabled()).toBe(true);
    await page.close();
  }, 120_000);

  test("an environment dropped on the viewport uploads with its progress and lights the scene", async () => {
    const page = await open();
    const before = await pixels(page);
    const n = await shown(page);
    const bytes = readFileSync(resolve(import.meta.dirname, "../../scenes/assets/envs/city.exr")).toString("base64");
    await page.evaluate((b64) => {
      const raw = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
      const transfer = new DataTransfer();
      transfer.items.add(new File([raw], "dropped-city.exr", { type: "application/octet-stream" }));
      const viewport = document.getElementById("viewport")!;
      viewport.dispatchEvent(new DragEvent("dragover", { dataTransfer: transfer, bubbles: true, cancelable: true }));
      viewport.dispatchEvent(new DragEvent("drop", { dataTransfer: transfer, bubbles: true, cancelable: true }));
    }, bytes);
    await page.waitForFunction(() => (document.getElementById("environment") as HTMLSelectElement).selectedOptions[0]?.textContent?.startsWith("dropped-city.exr"));
    await nextFrame(page, n);
    expect(await page.textContent("#error-upload")).toBe("");
    // The progress reached the whole file and was put away; the drop target's highlight is gone.
    expect(await page.getAttribute("#upload-progress", "data-reported")).toBe("1");
    expect(await page.isHidden("#upload-progress")).toBe(true);
    expect(await page.getAttribute("#viewport", "class")).not.toContain("dropping");
    expect(difference(before, await pixels(page))).toBeGreaterThan(1);
    await page.close();
  }, 120_000);

  test("a material swapped in the in–out mode stays there, and one its factors cannot represent is refused", async () => {
    const page = await open();
    // The count before the change: its frame may arrive before the next read of it.
    const before = await shown(page);
    await page.selectOption("#mode", "inout");
    await nextFrame(page, before);
    const baked = await pixels(page);
    const clay = page.locator("#materials label", { hasText: "clay" });
    await clay.locator("select").selectOption("ggx");
    // α 0.05, the grid's first member: far from the baked α 0.6.
    await page.waitForFunction(() => (document.getElementById("error-material")!.textContent ?? "").length > 0);
    expect(await page.textContent("#error-material")).toMatch(/^material_not_representable: .*\(set_material #\d+\)$/);
    expect(await page.inputValue("#mode")).toBe("inout");
    // α 0.8, near the baked lobe: projected onto its factors within the bound, and rendered.
    const n = await shown(page);
    const grid = [0.05, 0.075, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0];
    await clay.locator("input[type=range]").evaluate((input, i) => {
      (input as HTMLInputElement).value = String(i);
      input.dispatchEvent(new Event("input"));
    }, grid.indexOf(0.8));
    await nextFrame(page, n);
    expect(await clay.locator("output").textContent()).toBe("alpha 0.8");
    expect(await page.inputValue("#mode")).toBe("inout");
    expect(await page.textContent("#error")).toBe("");
    expect(difference(baked, await pixels(page))).toBeGreaterThan(0.5);
    await page.screenshot({ path: join(artifacts, "inout.png") });
    await page.close();
  }, 120_000);

  test("a refused control message shows its error next to its panel", async () => {
    const page = await open();
    // In the triple mode, a GGX α off the family's grid (the panel offers only grid members).
    const before = await shown(page);
    await page.selectOption("#mode", "triple");
    await nextFrame(page, before);
    await page.evaluate(() =>
      (window as unknown as { relight: { session: { setMaterial(m: unknown): void } } }).relight.session.setMaterial({ clay: { type: "rough_conductor", alpha: 0.33 } }),
    );
    await page.waitForFunction(() => (document.getElementById("error-material")!.textContent ?? "").length > 0);
    expect(await page.textContent("#error-material")).toMatch(/^material_\w+: .*\(set_material #\d+\)$/);
    expect(await page.textContent("#error")).toBe("");
    await page.close();
  }, 90_000);

  test("the frame saves as PNG and as EXR", async () => {
    const page = await open();
    for (const [button, magic] of [["#save-png", [0x89, 0x50, 0x4e, 0x47]], ["#save-exr", [0x76, 0x2f, 0x31, 0x01]]] as const) {
      const download = page.waitForEvent("download");
      await page.click(button);
      const file = await (await download).path();
      const bytes = (await import("node:fs")).readFileSync(file!);
      expect(Array.from(bytes.subarray(0, 4))).toEqual(magic);
    }
    await page.close();
  }, 90_000);

  test("an invalid upload shows the server's error", async () => {
    const page = await open();
    await page.setInputFiles("#upload", { name: "broken.exr", mimeType: "application/octet-stream", buffer: Buffer.from("not an image at all") });
    await page.waitForFunction(() => (document.getElementById("error-upload")!.textContent ?? "").length > 0);
    expect(await page.textContent("#error-upload")).toMatch(/broken\.exr refused: unsupported_format/);
    await page.close();
  }, 90_000);

  test("double-click frames the scene and Home returns to the preset", async () => {
    const page = await open();
    const preset = await pixels(page);
    let n = await shown(page);
    await page.dblclick("#frame");
    await nextFrame(page, n);
    type Framed = { target: number[]; bounds: { min: number[]; max: number[] } | undefined };
    const framed = await page.evaluate(() => {
      const r = (window as unknown as { relight: { state: { orbit: { target: number[] }; scene: { bounds?: { min: number[]; max: number[] } } } } }).relight;
      return { target: r.state.orbit.target, bounds: r.state.scene.bounds } as Framed;
    });
    expect(framed.bounds).toBeDefined();
    for (let c = 0; c < 3; c++) {
      expect(framed.target[c]).toBeCloseTo(0.5 * (framed.bounds!.min[c]! + framed.bounds!.max[c]!), 5);
    }
    expect(difference(await pixels(page), preset)).toBeGreaterThan(2);
    await page.screenshot({ path: join(artifacts, "framed.png") });
    n = await shown(page);
    await page.keyboard.press("Home");
    await nextFrame(page, n);
    expect(difference(await pixels(page), preset)).toBe(0);
    await page.close();
  }, 90_000);

  test("the SH mode is lit by coefficients the browser projects, as the server would, at the order chosen", async () => {
    const page = await open();
    const wavelet = await pixels(page);
    let n = await shown(page);
    await page.selectOption("#mode", "sh");
    await nextFrame(page, n);
    expect(await page.isVisible("#sh-controls")).toBe(true);
    expect(await page.isVisible("#haar-controls")).toBe(false);
    const error = async () => Number((await page.textContent("#approximation"))!.match(/error ([\d.]+)%/)![1]);
    expect(await page.textContent("#approximation")).toMatch(/SH order 6: 49 coefficients/);
    const at6 = await error();
    const sh6 = await pixels(page);
    await page.screenshot({ path: join(artifacts, "sh-order-6.png") });

    // The server's own SH lighting of the same environment (projected from its full-resolution
    // map, turned by its SH rotation), rendered over HTTP from the same camera.
    const server = async () =>
      page.evaluate(async () => {
        const r = (window as unknown as { relight: { state: { scene: { id: string }; setup: { environment: string; rotationDeg: number; exposureEv: number }; orbit: { camera(w: number, h: number): unknown } } } }).relight;
        const c = document.getElementById("frame") as HTMLCanvasElement;
        const s = r.state.setup;
        const body = {
          mode: "sh",
          lighting: { kind: "environment", name: s.environment, rotation_deg: s.rotationDeg, exposure_ev: s.exposureEv },
          view: { kind: "camera", camera: r.state.orbit.camera(c.width, c.height) },
          output: { format: "jpeg", quality: 90, background: "environment", antialias: true },
        };
        const response = await fetch(`/v1/scenes/${r.state.scene.id}/render`, { method: "POST", headers: { "content-type": "application/json" }, body: JSON.stringify(body) });
        const bitmap = await createImageBitmap(await response.blob());
        const canvas = new OffscreenCanvas(bitmap.width, bitmap.height);
        const ctx = canvas.getContext("2d")!;
        ctx.drawImage(bitmap, 0, 0);
        return { width: bitmap.width, height: bitmap.height, data: Array.from(ctx.getImageData(0, 0, bitmap.width, bitmap.height).data) };
      });
    const serverFrame = await server();
    const agreement = difference(sh6, serverFrame);
    console.log(`SH in the browser against the server's SH projection: ${agreement.toFixed(2)} of 255; against the wavelet frame ${difference(sh6, wavelet).toFixed(2)}`);
    // The bundled maps are 512 wide, so the browser projects the very map the server does, through
    // the same cubemap, texel means and rotation: the coefficients agree to f32 rounding, the
    // frames to the JPEG code (measured 0.00).
    expect(agreement).toBeLessThan(0.1);

    // The 9-term irradiance map: a larger error and a different frame.
    n = await shown(page);
    await page.click("#sh-nine");
    await nextFrame(page, n);
    expect(await page.textContent("#approximation")).toMatch(/SH order 2: 9 coefficients/);
    expect(await error()).toBeGreaterThan(at6);
    const sh2 = await pixels(page);
    expect(difference(sh2, sh6)).toBeGreaterThan(0.5);
    expect(await page.inputValue("#sh-order")).toBe("2");
    await page.screenshot({ path: join(artifacts, "sh-order-2.png") });

    // A turn of the environment is a rotation of the coefficients, and matches the server's again.
    n = await shown(page);
    await setRange(page, "sh-order", 6);
    await setRange(page, "rotation", 100);
    await nextFrame(page, n);
    expect(difference(await pixels(page), sh6)).toBeGreaterThan(2);
    const turned = await pixels(page);
    expect(difference(turned, await server())).toBeLessThan(0.1);

    // The shareable URL restores the mode, the order and the frame.
    const copy = await open(page.url());
    expect(await copy.inputValue("#mode")).toBe("sh");
    expect(await copy.inputValue("#sh-order")).toBe("6");
    expect(difference(await pixels(copy), turned)).toBe(0);
    await copy.close();

    // Back to the wavelet mode, where the whole Haar lighting goes again: the frame is the one the
    // same set-up gave before the SH mode.
    n = await shown(page);
    await setRange(page, "rotation", 0);
    await page.selectOption("#mode", "wavelet");
    await nextFrame(page, n);
    expect(await page.textContent("#approximation")).toMatch(/200 of 1536 coefficients/);
    expect(difference(await pixels(page), wavelet)).toBe(0);
    await page.close();
  }, 150_000);

  test("the environment itself shows behind the scene, not the kept coefficients", async () => {
    const page = await open();
    // The sky above the ground, with the backdrop the client sends, then without it.
    const withBackdrop = detail(await pixels(page), 0.05, 0.0, 0.95, 0.12);
    await page.screenshot({ path: join(artifacts, "backdrop.png") });
    const n = await shown(page);
    await page.evaluate(() => {
      const r = (window as unknown as { relight: { session: { setBackdrop(b: null): void } } }).relight;
      r.session.setBackdrop(null);
    });
    await nextFrame(page, n);
    const approximated = detail(await pixels(page), 0.05, 0.0, 0.95, 0.12);
    console.log(`backdrop detail: environment ${withBackdrop.toFixed(3)}, approximation ${approximated.toFixed(3)}`);
    // Measured 0.126 against 0.006 (the sunset sky is smooth, the flat texels flatter).
    expect(withBackdrop).toBeGreaterThan(0.06);
    expect(withBackdrop).toBeGreaterThan(5 * approximated);
    await page.close();
  }, 90_000);

  test("a fixed-view (pixel) scene says its view is fixed, shows its camera's frame, and a drag leaves it", async () => {
    const page = await open();
    const n = await shown(page);
    await page.selectOption("#scene", "pixels");
    await nextFrame(page, n);
    expect(await page.isVisible("#view-note")).toBe(true);
    expect(await page.textContent("#view-note")).toMatch(/fixed camera/);
    const before = await pixels(page);
    // The baked camera's pixels, 128², lit.
    expect([before.width, before.height]).toEqual([128, 128]);
    expect(luminance(before)).toBeGreaterThan(10);
    await page.screenshot({ path: join(artifacts, "pixels.png") });
    const sent = await page.evaluate(() => (window as unknown as { relight: { session: { lastSent: number } } }).relight.session.lastSent);
    const box = (await page.locator("#frame").boundingBox())!;
    await page.mouse.move(box.x + box.width * 0.3, box.y + box.height * 0.5);
    await page.mouse.down();
    await page.mouse.move(box.x + box.width * 0.7, box.y + box.height * 0.4, { steps: 8 });
    await page.mouse.up();
    await page.waitForTimeout(500);
    const after = await page.evaluate(() => (window as unknown as { relight: { session: { lastSent: number } } }).relight.session.lastSent);
    expect(after).toBe(sent);
    expect(difference(await pixels(page), before)).toBe(0);
    await page.close();
  }, 90_000);

  test("the shareable URL restores the same frame", async () => {
    const page = await open();
    const n = await shown(page);
    await setRange(page, "rotation", -60);
    await setRange(page, "exposure", 1.5);
    await nextFrame(page, n);
    const url = page.url();
    const original = await pixels(page);
    const copy = await open(url);
    expect(await copy.inputValue("#rotation")).toBe("-60");
    expect(await copy.inputValue("#exposure")).toBe("1.5");
    expect(difference(await pixels(copy), original)).toBe(0);
    await page.close();
    await copy.close();
  }, 90_000);

  test("the shareable URL restores a swapped material and its colour", async () => {
    const page = await open();
    const clay = page.locator("#materials label", { hasText: "clay" });
    let n = await shown(page);
    await clay.locator("select").selectOption("ggx");
    await nextFrame(page, n);
    n = await shown(page);
    await clay.locator("input[type=range]").evaluate((input) => {
      (input as HTMLInputElement).value = "3";
      input.dispatchEvent(new Event("input"));
    });
    await clay.locator("input[type=color]").evaluate((input) => {
      (input as HTMLInputElement).value = "#ffc868";
      input.dispatchEvent(new Event("input"));
    });
    await nextFrame(page, n);
    const original = await pixels(page);
    const copy = await open(page.url());
    const restored = copy.locator("#materials label", { hasText: "clay" });
    expect(await copy.inputValue("#mode")).toBe("triple");
    expect(await restored.locator("select").inputValue()).toBe("ggx");
    expect(await restored.locator("output").textContent()).toBe("alpha 0.15");
    expect(await restored.locator("input[type=color]").inputValue()).toBe("#ffc868");
    expect(difference(await pixels(copy), original)).toBe(0);
    await page.close();
    await copy.close();
  }, 150_000);
});
