import { afterEach, beforeEach, describe, expect, it, vi } from "vitest";
import { EventStream, type ServerEvent, type Socket, type StreamStatus } from "./events";
import { setApiKey } from "./key";

class FakeSocket implements Socket {
  onmessage: ((e: { data: string }) => void) | null = null;
  onclose: ((e: { code?: number; reason?: string }) => void) | null = null;
  onopen: (() => void) | null = null;
  closed = false;
  sent: string[] = [];
  constructor(public url: string) {}
  close(): void {
    this.closed = true;
    this.onclose?.({ code: 1006 });
  }
  send(data: string): void {
    this.sent.push(data); // what the client sends
  }
  deliver(e: object): void {
    this.onmessage?.({ data: JSON.stringify(e) }); // what the server sends
  }
}

describe("EventStream", () => {
  let sockets: FakeSocket[];
  const made: EventStream[] = [];
  beforeEach(() => {
    vi.useFakeTimers();
    sockets = [];
  });
  afterEach(() => {
    for (const s of made.splice(0)) s.close(); // a refused one waits for a key change: not into the next test
    setApiKey("");
    vi.useRealTimers();
  });

  function stream(jobs: number[] = []): { seen: ServerEvent[]; s: EventStream; statuses: StreamStatus[] } {
    const seen: ServerEvent[] = [];
    const statuses: StreamStatus[] = [];
    const s = new EventStream((e) => seen.push(e), jobs, (url) => {
      const f = new FakeSocket(url);
      sockets.push(f);
      return f;
    }, "ws://x", (st) => statuses.push(st));
    made.push(s);
    return { seen, s, statuses };
  }

  it("reconnects after the server goes away and asks for what it missed", () => {
    const { seen, s } = stream([7]);
    expect(sockets[0].url).toBe("ws://x/api/events?job=7&auth=message");
    sockets[0].onopen?.();
    sockets[0].deliver({ kind: "hello", id: 0 });
    sockets[0].deliver({ kind: "job", id: 3, job: 7, state: "running" });
    sockets[0].deliver({ kind: "sample", id: 4, job: 7, done: 1 });
    sockets[0].onclose?.({ code: 1006 }); // server restart
    expect(sockets).toHaveLength(1);
    vi.advanceTimersByTime(1000);
    expect(sockets).toHaveLength(2);
    expect(sockets[1].url).toBe("ws://x/api/events?job=7&after=4&auth=message");
    sockets[1].deliver({ kind: "sample", id: 4, job: 7, done: 1 }); // a duplicate is dropped
    sockets[1].deliver({ kind: "sample", id: 5, job: 7, done: 2 });
    expect(seen.map((e) => e.id)).toEqual([3, 4, 5]);
    s.close();
    vi.advanceTimersByTime(60000);
    expect(sockets).toHaveLength(2);
  });

  it("backs off and never retries in a tight loop", () => {
    stream();
    for (let t = 0; t < 60000; t += 100) {
      const last = sockets[sockets.length - 1];
      if (!last.closed) last.close(); // the server refuses every connection at once
      vi.advanceTimersByTime(100);
    }
    expect(sockets.length).toBeLessThanOrEqual(8); // 1 + 2 + 4 + 8 + 15 + 15 + 15 s
  });

  it("watching everything starts from the newest event", () => {
    const { seen } = stream();
    sockets[0].deliver({ kind: "hello", id: 41 });
    sockets[0].deliver({ kind: "rig", id: 42, job: null, rig: "sim", state: "stopped" });
    sockets[0].onclose?.({ code: 1006 });
    vi.advanceTimersByTime(1000);
    expect(sockets[1].url).toBe("ws://x/api/events?after=42&auth=message");
    expect(seen).toHaveLength(1);
  });

  it("sends the key as its first message, never in the URL", () => {
    localStorage.setItem("btfscan-key", "btf_secret");
    stream([3]);
    sockets[0].onopen?.();
    expect(sockets[0].url).not.toContain("btf_secret");
    expect(sockets[0].sent).toEqual([JSON.stringify({ key: "btf_secret" })]);
    localStorage.removeItem("btfscan-key");
  });

  it("stops on a refused key, says why, and tries again only when asked", () => {
    const { s, statuses } = stream();
    sockets[0].onopen?.();
    sockets[0].onclose?.({ code: 4401, reason: "the API key is not valid (unknown or revoked)" });
    vi.advanceTimersByTime(60000);
    expect(sockets).toHaveLength(1);
    expect(statuses).toEqual([{ state: "refused", reason: "the API key is not valid (unknown or revoked)" }]);
    s.retry();
    expect(sockets).toHaveLength(2);
    sockets[1].onopen?.();
    sockets[1].deliver({ kind: "hello", id: 1 });
    expect(statuses.at(-1)).toEqual({ state: "connected" });
  });

  it("connects again by itself once the refused key is dropped or another given, with that", () => {
    setApiKey("btf_revoked");
    const { statuses } = stream();
    sockets[0].onopen?.();
    expect(JSON.parse(sockets[0].sent[0])).toEqual({ key: "btf_revoked" });
    sockets[0].onclose?.({ code: 4401, reason: "the API key is not valid (unknown or revoked)" });
    expect(sockets).toHaveLength(1);
    setApiKey(""); // what the session does when it finds the key refused
    expect(sockets).toHaveLength(2);
    sockets[1].onopen?.();
    expect(JSON.parse(sockets[1].sent[0])).toEqual({ key: null });
    sockets[1].deliver({ kind: "hello", id: 1 });
    expect(statuses.at(-1)).toEqual({ state: "connected" });
    setApiKey("btf_other"); // a change while connected does not reconnect by itself (the Keys view does)
    expect(sockets).toHaveLength(2);
  });
});
