import { svelte } from "@sveltejs/vite-plugin-svelte";
import { defineConfig } from "vitest/config";

// `npm run dev` proxies the API to a server on :8000; `npm run build` writes dist/, which the server serves at /.
export default defineConfig(({ mode }) => ({
  plugins: [svelte()],
  server: { proxy: { "/api": { target: "http://127.0.0.1:8000", ws: true } } },
  build: { chunkSizeWarningLimit: 1200 }, // plotly's partial bundle is one chunk of about 1.1 MB, loaded lazily
  test: { environment: "jsdom", include: ["src/**/*.test.ts"] },
  resolve: mode === "test" ? { conditions: ["browser"] } : undefined, // Svelte's client build under vitest
}));
