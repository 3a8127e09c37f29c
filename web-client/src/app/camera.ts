// An orbit camera around a target: drag to orbit, wheel to zoom, double-click to frame the scene,
// Home to return to the preset it started from. World +Y is up, the field of view is horizontal
// and the vertical one follows from the aspect: tan(fov_y / 2) = tan(fov_x / 2) · H / W
// (protocol/src/camera.rs).

import type { Bounds, Camera } from "../protocol";

/// How much room `frame` leaves around the box's bounding sphere (1: it touches the frame).
const FRAME_MARGIN = 1.05;

export class OrbitCamera {
  target: [number, number, number] = [0, 0, 0];
  distance = 1;
  /// Angle about +Y from +Z towards +X, radians.
  yaw = 0;
  /// Elevation above the horizontal plane, radians.
  pitch = 0;
  fovDeg = 40;
  private preset: Camera | null = null;

  /// Starts from `camera`'s position and target (and returns there on `reset`).
  setPreset(camera: Camera): void {
    this.preset = camera;
    this.reset();
  }

  reset(): void {
    const c = this.preset;
    if (!c) {
      return;
    }
    this.target = [...c.target];
    const d = [c.origin[0] - c.target[0], c.origin[1] - c.target[1], c.origin[2] - c.target[2]];
    this.distance = Math.hypot(d[0]!, d[1]!, d[2]!) || 1;
    this.yaw = Math.atan2(d[0]!, d[2]!);
    this.pitch = Math.asin(Math.max(-1, Math.min(1, d[1]! / this.distance)));
    this.fovDeg = c.fov_x_deg;
  }

  /// Frames `bounds` in a `width × height` frame from the current direction of view: the target
  /// moves to the box's centre and the distance becomes the one at which the box's bounding sphere
  /// fits the narrower field of view, with `FRAME_MARGIN` to spare.
  frame(bounds: Bounds, width: number, height: number): void {
    const centre = [0, 1, 2].map((c) => 0.5 * (bounds.min[c]! + bounds.max[c]!)) as [number, number, number];
    const radius = 0.5 * Math.hypot(...[0, 1, 2].map((c) => bounds.max[c]! - bounds.min[c]!));
    const tanX = Math.tan((this.fovDeg * Math.PI) / 360);
    const tanHalf = Math.min(tanX, (tanX * height) / width);
    const sinHalf = tanHalf / Math.hypot(1, tanHalf);
    this.target = centre;
    this.distance = Math.max(1e-3, (FRAME_MARGIN * radius) / sinHalf);
  }

  /// Turns by a drag of (dx, dy) pixels.
  orbit(dx: number, dy: number): void {
    this.yaw -= dx * 0.008;
    this.pitch = Math.max(-1.5, Math.min(1.5, this.pitch + dy * 0.008));
  }

  /// Moves towards (negative `steps`) or away from the target.
  zoom(steps: number): void {
    this.distance = Math.max(1e-3, this.distance * Math.exp(steps * 0.0015));
  }

  /// The camera for a `width × height` frame.
  camera(width: number, height: number): Camera {
    const cp = Math.cos(this.pitch);
    const origin: [number, number, number] = [
      this.target[0] + this.distance * cp * Math.sin(this.yaw),
      this.target[1] + this.distance * Math.sin(this.pitch),
      this.target[2] + this.distance * cp * Math.cos(this.yaw),
    ];
    return { origin, target: [...this.target], up: [0, 1, 0], fov_x_deg: this.fovDeg, width, height };
  }
}
