import { defineConfig } from "vitest/config";

// The unit tests (the basis against the Rust vectors); `npm run e2e` runs the browser tests.
export default defineConfig({
  test: { include: ["test/**/*.test.ts"] },
});
