// The API key the dashboard holds, in this browser's localStorage: the one owner of it. Requests (api.ts) and
// the live stream (events.ts) read it here; the session (session.svelte.ts) and the Keys view change it.
const KEY = "btfscan-key";

export function apiKey(): string {
  return globalThis.localStorage?.getItem(KEY) ?? "";
}

export function setApiKey(key: string): void {
  if (key) localStorage.setItem(KEY, key.trim());
  else localStorage.removeItem(KEY);
}
