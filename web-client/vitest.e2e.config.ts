import { defineConfig } from "vitest/config";

// The end-to-end tests: headless Chromium against the real server (see e2e/server.ts), one file at a
// time.
export default defineConfig({
  test: { include: ["e2e/**/*.e2e.test.ts"], fileParallelism: false, testTimeout: 90_000, hookTimeout: 120_000 },
});
