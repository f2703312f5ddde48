// Live events from /api/events: reconnects by itself (1 s, doubling to 15 s) after the server goes away,
// and asks for what it missed (`after` = the last event id it saw), so a restart loses nothing.
import { apiKey } from "./api";

export interface ServerEvent {
  id: number;
  kind: "job" | "sample" | "rig" | "retry" | "queue" | "hello";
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
  onmessage: ((e: { data: string }) => void) | null;
  onclose: (() => void) | null;
  onopen: (() => void) | null;
};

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
    private onStatus: (connected: boolean) => void = () => {},
  ) {
    this.connect();
  }

  url(): string {
    const q = new URLSearchParams();
    for (const j of this.jobs) q.append("job", String(j));
    if (this.last !== null) q.set("after", String(this.last));
    const key = apiKey();
    if (key) q.set("key", key);
    return `${this.base}/api/events?${q}`;
  }

  private connect(): void {
    if (this.stopped) return;
    const socket = this.open(this.url());
    this.socket = socket;
    socket.onopen = () => {
      this.delay = 1000;
      this.connected = true;
      this.onStatus(true);
    };
    socket.onmessage = (m) => {
      const e = JSON.parse(m.data) as ServerEvent;
      if (e.kind === "hello") {
        if (this.last === null && this.jobs.length === 0) this.last = e.id; // watching everything: from now on
        return;
      }
      if (this.last !== null && e.id <= this.last) return; // already seen before a reconnect
      this.last = e.id;
      this.onEvent(e);
    };
    socket.onclose = () => {
      this.connected = false;
      this.onStatus(false);
      if (this.stopped) return;
      this.timer = setTimeout(() => this.connect(), this.delay);
      this.delay = Math.min(this.delay * 2, 15000);
    };
  }

  close(): void {
    this.stopped = true;
    if (this.timer) clearTimeout(this.timer);
    this.socket?.close();
  }
}
