import { defineConfig } from "vite";

// `npm run dev` serves the client with hot reload and forwards the API to a server on :8080;
// `npm run build` writes dist/, which `relight serve` serves at /.
export default defineConfig({
  build: { outDir: "dist", emptyOutDir: true, target: "es2022" },
  server: {
    proxy: {
      "/v1": { target: "http://127.0.0.1:8080", ws: true },
    },
  },
});
