import { defineConfig } from "vitest/config";

// `npm run dev` proxies the API (HTTP and WebSocket) to a running `suture serve`
// (SUTURE_API, default http://127.0.0.1:8080), so the UI and the API share an origin.
const api = process.env.SUTURE_API ?? "http://127.0.0.1:8080";

export default defineConfig({
  base: "./",
  build: {
    outDir: "dist",
    emptyOutDir: true,
    sourcemap: false,
    chunkSizeWarningLimit: 1200,
  },
  server: {
    proxy: {
      "/api": { target: api, ws: true, changeOrigin: false },
    },
  },
  test: {
    include: ["src/**/*.test.ts"],
    environment: "node",
  },
});
