// Live events from /api/events: reconnects by itself (1 s, doubling to 15 s) after the server goes away,
// and asks for what it missed (`after` = the last event id it saw), so a restart loses nothing.
import { apiKey, onceKeyChanges } from "./key";

export interface ServerEvent {
  id: number;
  kind: "job" | "sample" | "rig" | "retry" | "queue" | "calibration" | "hello";
  job: number | null;
  rig: string | null;
  at: string;
  state?: string;
  error?: string;
  done?: number;
  of?: number;
  eta_s?: number;
  order?: number;
  t?: number;
  mean_luminance?: number;
  scan?: number;
  [key: string]: unknown;
}

export type Socket = Pick<WebSocket, "close"> & {
  send(data: string): void;
  onmessage: ((e: { data: string }) => void) | null;
  onclose: ((e: { code?: number; reason?: string }) => void) | null;
  onopen: (() => void) | null;
};

/** connected; reconnecting (the server went away: trying again); refused (the key: tried again when it changes). */
export type StreamStatus = { state: "connected" } | { state: "reconnecting" } | { state: "refused"; reason: string };

export class EventStream {
  private socket: Socket | null = null;
  private last: number | null = null;
  private delay = 1000;
  private timer: ReturnType<typeof setTimeout> | null = null;
  private stopped = false;
  connected = false;

  constructor(
    private onEvent: (e: ServerEvent) => void,
    private jobs: number[] = [],
    private open: (url: string) => Socket = (url) => new WebSocket(url) as unknown as Socket,
    private base: string = globalThis.location ? `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}` : "",
    private onStatus: (status: StreamStatus) => void = () => {},
  ) {
    this.connect();
  }

  /** The socket's URL: no key in it (the key is the first message), so none in logs or the console. */
  url(): string {
    const q = new URLSearchParams();
    for (const j of this.jobs) q.append("job", String(j));
    if (this.last !== null) q.set("after", String(this.last));
    q.set("auth", "message");
    return `${this.base}/api/events?${q}`;
  }

  private connect(): void {
    if (this.stopped) return;
    const socket = this.open(this.url());
    this.socket = socket;
    let opened = false;
    socket.onopen = () => {
      opened = true;
      socket.send(JSON.stringify({ key: apiKey() || null }));
    };
    socket.onmessage = (m) => {
      const e = JSON.parse(m.data) as ServerEvent;
      if (e.kind === "hello") {
        this.delay = 1000;
        this.connected = true;
        this.onStatus({ state: "connected" });
        if (this.last === null && this.jobs.length === 0) this.last = e.id; // watching everything: from now on
        return;
      }
      if (this.last !== null && e.id <= this.last) return; // already seen before a reconnect
      this.last = e.id;
      this.onEvent(e);
    };
    socket.onclose = (e) => {
      this.connected = false;
      if (this.stopped) return;
      if (opened && (e?.code === 4401 || e?.code === 4403)) {
        // the same key would be refused again: once it changes (another given, or this one dropped when the
        // session finds it revoked), connect with that
        onceKeyChanges(() => this.retry());
        this.onStatus({ state: "refused", reason: e.reason || "the server refused the key" });
        return;
      }
      this.onStatus({ state: "reconnecting" });
      this.timer = setTimeout(() => this.connect(), this.delay);
      this.delay = Math.min(this.delay * 2, 15000);
    };
  }

  /** Connect again now (after the key changed, or to stop waiting out the back-off). */
  retry(): void {
    if (this.stopped) return;
    if (this.timer) clearTimeout(this.timer);
    this.timer = null;
    this.delay = 1000;
    const old = this.socket;
    if (old) {
      old.onclose = null;
      old.close();
    }
    this.connect();
  }

  close(): void {
    this.stopped = true;
    if (this.timer) clearTimeout(this.timer);
    this.socket?.close();
  }
}
