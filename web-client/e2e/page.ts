// What the end-to-end tests do with a page: open it, wait for frames, read and compare them, and
// move its controls as a user would.

import type { Browser, Page } from "playwright-core";
import { expect } from "vitest";

/// Opens `url` in a new page (1200×700) and waits for its first frame; a script error on the page
/// fails the test.
export async function openPage(browser: Browser, url: string): Promise<Page> {
  const page = await browser.newPage({ viewport: { width: 1200, height: 700 } });
  page.on("pageerror", (e) => {
    throw e;
  });
  await page.goto(url);
  await nextFrame(page, 0);
  return page;
}

/// Frames shown so far.
export const shown = (page: Page) => page.evaluate(() => Number(document.getElementById("frame")!.dataset.shown ?? 0));

/// Waits until more than `after` frames were shown and no edit is waiting for its frame.
export async function nextFrame(page: Page, after: number): Promise<void> {
  await page.waitForFunction(
    (n) => {
      const r = (window as unknown as { relight?: { state: { lightingDirty: boolean; viewDirty: boolean }; session: { lastSent: number; lastReflected: number } } }).relight;
      const canvas = document.getElementById("frame")!;
      return Number(canvas.dataset.shown ?? 0) > n && r && !r.state.lightingDirty && !r.state.viewDirty && r.session.lastReflected === r.session.lastSent;
    },
    after,
    { timeout: 60_000 },
  );
}

/// The frame's pixels (RGBA) and size.
export async function pixels(page: Page): Promise<{ width: number; height: number; data: number[] }> {
  return page.evaluate(() => {
    const c = document.getElementById("frame") as HTMLCanvasElement;
    const d = c.getContext("2d")!.getImageData(0, 0, c.width, c.height).data;
    return { width: c.width, height: c.height, data: Array.from(d) };
  });
}

/// Mean absolute difference per channel, 0-255.
export function difference(a: { data: number[] }, b: { data: number[] }): number {
  expect(a.data.length).toBe(b.data.length);
  let s = 0;
  for (let i = 0; i < a.data.length; i++) {
    s += Math.abs(a.data[i]! - b.data[i]!);
  }
  return s / a.data.length;
}

/// The fraction of horizontally adjacent pixel pairs in a region (fractions of the frame) whose
/// green differs by more than 2 of 255: near 1 for a photograph, near 0 for a backdrop of flat cube
/// texels.
export function detail(p: { width: number; height: number; data: number[] }, x0: number, y0: number, x1: number, y1: number): number {
  let differing = 0;
  let pairs = 0;
  for (let y = Math.floor(y0 * p.height); y < Math.floor(y1 * p.height); y++) {
    for (let x = Math.floor(x0 * p.width); x + 1 < Math.floor(x1 * p.width); x++) {
      const o = 4 * (y * p.width + x);
      differing += Math.abs(p.data[o + 1]! - p.data[o + 5]!) > 2 ? 1 : 0;
      pairs++;
    }
  }
  return differing / pairs;
}

/// Mean luminance of a region (fractions of the frame), 0-255.
export function luminance(p: { width: number; height: number; data: number[] }, x0 = 0, y0 = 0, x1 = 1, y1 = 1): number {
  let s = 0;
  let n = 0;
  for (let y = Math.floor(y0 * p.height); y < Math.floor(y1 * p.height); y++) {
    for (let x = Math.floor(x0 * p.width); x < Math.floor(x1 * p.width); x++) {
      const o = 4 * (y * p.width + x);
      s += 0.2126 * p.data[o]! + 0.7152 * p.data[o + 1]! + 0.0722 * p.data[o + 2]!;
      n++;
    }
  }
  return s / n;
}

/// Mean red minus mean blue of a region (fractions of the frame), 0-255.
export function warmth(p: { width: number; height: number; data: number[] }, x0: number, y0: number, x1: number, y1: number): number {
  let s = 0;
  let n = 0;
  for (let y = Math.floor(y0 * p.height); y < Math.floor(y1 * p.height); y++) {
    for (let x = Math.floor(x0 * p.width); x < Math.floor(x1 * p.width); x++) {
      const o = 4 * (y * p.width + x);
      s += p.data[o]! - p.data[o + 2]!;
      n++;
    }
  }
  return s / n;
}

export async function setRange(page: Page, id: string, value: number): Promise<void> {
  await page.evaluate(
    ([id, value]) => {
      const input = document.getElementById(id as string) as HTMLInputElement;
      input.dispatchEvent(new PointerEvent("pointerdown"));
      input.value = String(value);
      input.dispatchEvent(new Event("input"));
    },
    [id, value] as const,
  );
}
