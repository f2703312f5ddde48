// Whether the dashboard is in touch with the server, shown on every page: connected, reconnecting since a
// time, offline (no answer for OFFLINE_AFTER_MS, or the browser has no network), or refused (the key). The
// app-wide event stream is the witness; a failed request says so at once, a successful one stamps `asOf`.
import { EventStream, type ServerEvent, type StreamStatus } from "./events";

export const OFFLINE_AFTER_MS = 30_000;

export type ConnectionState = "connecting" | "connected" | "reconnecting" | "offline" | "refused";

export const connection = $state<{ state: ConnectionState; since: number | null; asOf: number | null; reason: string | null }>({
  state: "connecting",
  since: null,
  asOf: null,
  reason: null,
});

const reconnected = new Set<() => void>();
const listeners = new Set<(e: ServerEvent) => void>();
let stream: EventStream | null = null;
let clock: ReturnType<typeof setInterval> | undefined;

function set(state: ConnectionState, reason: string | null = null): void {
  if (connection.state !== state) connection.since = Date.now();
  const back = state === "connected" && connection.state !== "connected" && connection.state !== "connecting";
  connection.state = state;
  connection.reason = reason;
  if (state === "connected") connection.asOf = Date.now();
  if (back) for (const f of reconnected) f();
}

// told when the server refuses the stream's key (revoked while the page was open): the session checks it again
const refusals = new Set<() => void>();
export function onStreamRefused(f: () => void): void {
  refusals.add(f);
}

function status(s: StreamStatus): void {
  if (s.state === "refused") {
    set("refused", s.reason);
    for (const f of refusals) f();
  }
  else if (s.state === "connected") set("connected");
  else if (connection.state !== "offline") set("reconnecting");
}

/** A request got an answer (any answer: the server is there; if a failed request had said otherwise while
 *  the live socket stayed open, this is the word that it is back). */
export function answered(): void {
  connection.asOf = Date.now();
  if (connection.state === "reconnecting" || connection.state === "offline") set("connected");
}

/** A request got no answer: the server or the network is gone (the stream will confirm or retry). */
export function unanswered(): void {
  if (connection.state === "connected" || connection.state === "connecting") set("reconnecting");
}

/** Run `f` each time the connection comes back after a loss (views reload what they show). */
export function onReconnect(f: () => void): () => void {
  reconnected.add(f);
  return () => reconnected.delete(f);
}

/** Every live event of every job and rig, to whoever listens (the tab title, end-of-scan notices). */
export function onEvent(f: (e: ServerEvent) => void): () => void {
  listeners.add(f);
  return () => listeners.delete(f);
}

/** The app-wide stream; `restart` after the key changed. */
export function watch(): void {
  if (stream) {
    stream.retry();
    return;
  }
  stream = new EventStream((e) => listeners.forEach((f) => f(e)), [], undefined, undefined, status);
  clock = setInterval(() => {
    const quiet = connection.state === "reconnecting" && connection.since !== null && Date.now() - connection.since > OFFLINE_AFTER_MS;
    if (quiet || (globalThis.navigator && navigator.onLine === false && connection.state !== "refused")) {
      if (connection.state !== "offline") {
        const since = connection.since;
        set("offline");
        connection.since = since ?? Date.now(); // offline since the answers stopped, not since we gave up
      }
    }
  }, 1000);
}

export function stopWatching(): void {
  stream?.close();
  stream = null;
  clearInterval(clock);
}

/** "12:04:31" */
export function clockTime(ms: number | null): string {
  return ms === null ? "–" : new Date(ms).toLocaleTimeString([], { hour: "2-digit", minute: "2-digit", second: "2-digit" });
}
