// The API key the dashboard holds, in this browser's localStorage: the one owner of it. Requests (api.ts) and
// the live stream (events.ts) read it here; the session (session.svelte.ts) and the Keys view change it.
const KEY = "btfscan-key";

export function apiKey(): string {
  return globalThis.localStorage?.getItem(KEY) ?? "";
}

const changed = new Set<() => void>();

export function setApiKey(key: string): void {
  const was = apiKey();
  if (key) localStorage.setItem(KEY, key.trim());
  else localStorage.removeItem(KEY);
  if (apiKey() !== was) for (const f of [...changed]) f();
}

/** Run `f` once, the next time the key changes (given, forgotten, or dropped as refused). */
export function onceKeyChanges(f: () => void): void {
  const once = () => {
    changed.delete(once);
    f();
  };
  changed.add(once);
}
