// The orbit camera's framing against the pinhole convention of protocol/src/camera.rs.

import { describe, expect, it } from "vitest";

import { OrbitCamera } from "../src/app/camera";
import type { Bounds, Camera } from "../src/protocol";

type V3 = [number, number, number];
const sub = (a: V3, b: V3): V3 => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const dot = (a: V3, b: V3) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a: V3, b: V3): V3 => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const unit = (a: V3): V3 => {
  const l = Math.hypot(...a);
  return [a[0] / l, a[1] / l, a[2] / l];
};

/// `Camera::project` (protocol/src/camera.rs): film coordinates in pixels, or null behind the eye.
function project(c: Camera, p: V3): [number, number] | null {
  const forward = unit(sub(c.target, c.origin));
  const right = unit(cross(forward, c.up));
  const up = cross(right, forward);
  const rel = sub(p, c.origin);
  const depth = dot(rel, forward);
  if (depth <= 0) {
    return null;
  }
  const t = Math.tan((c.fov_x_deg * Math.PI) / 360);
  const sx = dot(rel, right) / (depth * t);
  const sy = dot(rel, up) / (depth * t * (c.height / c.width));
  return [0.5 * c.width * (sx + 1), 0.5 * c.height * (1 - sy)];
}

const corners = (b: Bounds): V3[] =>
  [0, 1, 2, 3, 4, 5, 6, 7].map((i) => [
    (i & 1 ? b.max : b.min)[0],
    (i & 2 ? b.max : b.min)[1],
    (i & 4 ? b.max : b.min)[2],
  ]);

describe("OrbitCamera.frame", () => {
  const bounds: Bounds = { min: [-0.3, -0.5, -2.0], max: [1.7, 0.9, 0.4] };
  for (const [width, height] of [
    [512, 512],
    [800, 300],
    [300, 800],
  ] as const) {
    for (const [yaw, pitch] of [
      [0, 0.3],
      [2.2, -0.7],
      [-1.0, 1.2],
    ] as const) {
      it(`puts the whole box in a ${width}×${height} frame, seen from yaw ${yaw}, pitch ${pitch}`, () => {
        const orbit = new OrbitCamera();
        orbit.fovDeg = 40;
        orbit.yaw = yaw;
        orbit.pitch = pitch;
        orbit.frame(bounds, width, height);
        const camera = orbit.camera(width, height);
        // The direction of view is kept and the target is the box's centre.
        expect(orbit.yaw).toBe(yaw);
        expect(orbit.target).toEqual([0.7, 0.2, -0.8].map((x) => expect.closeTo(x, 6)));
        let reach = 0;
        for (const p of corners(bounds)) {
          const film = project(camera, p);
          expect(film).not.toBeNull();
          const [x, y] = film!;
          expect(x).toBeGreaterThanOrEqual(0);
          expect(x).toBeLessThanOrEqual(width);
          expect(y).toBeGreaterThanOrEqual(0);
          expect(y).toBeLessThanOrEqual(height);
          reach = Math.max(reach, Math.abs(x / width - 0.5) * 2, Math.abs(y / height - 0.5) * 2);
        }
        // Framed, not lost in the distance: some corner reaches past half the way to the edge.
        expect(reach).toBeGreaterThan(0.5);
      });
    }
  }
});
