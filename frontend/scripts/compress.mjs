// After `vite build`: a gzip and a brotli copy beside every text file of dist/ worth compressing, so the server
// sends the smaller one the browser accepts without compressing per request. Prints what each asset weighs.
import { readdirSync, readFileSync, statSync, writeFileSync } from "node:fs";
import { dirname, extname, join, relative } from "node:path";
import { fileURLToPath } from "node:url";
import { brotliCompressSync, constants, gzipSync } from "node:zlib";

const dist = join(dirname(fileURLToPath(import.meta.url)), "..", "dist");
const TEXT = new Set([".js", ".css", ".html", ".svg", ".json", ".map", ".txt"]);

function* files(dir) {
  for (const name of readdirSync(dir)) {
    const path = join(dir, name);
    if (statSync(path).isDirectory()) yield* files(path);
    else yield path;
  }
}

const kB = (n) => `${(n / 1024).toFixed(1)} kB`;
for (const path of [...files(dist)]) {
  if (!TEXT.has(extname(path))) continue;
  const raw = readFileSync(path);
  if (raw.length < 1024) continue;
  const gz = gzipSync(raw, { level: 9 });
  const br = brotliCompressSync(raw, {
    params: { [constants.BROTLI_PARAM_QUALITY]: 11, [constants.BROTLI_PARAM_SIZE_HINT]: raw.length },
  });
  writeFileSync(`${path}.gz`, gz);
  writeFileSync(`${path}.br`, br);
  console.log(`${relative(dist, path)}: ${kB(raw.length)}, gzip ${kB(gz.length)}, brotli ${kB(br.length)}`);
}
