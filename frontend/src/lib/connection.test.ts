import { afterEach, describe, expect, it, vi } from "vitest";
import { answered, connection, onReconnect, unanswered } from "./connection.svelte";

describe("the connection state", () => {
  afterEach(() => vi.useRealTimers());

  it("says reconnecting from a failed request and connected again at the next answer, reloading views", () => {
    vi.useFakeTimers();
    vi.setSystemTime(new Date("2026-12-14T10:00:00Z"));
    connection.state = "connected";
    const reloads: number[] = [];
    const off = onReconnect(() => reloads.push(Date.now()));
    unanswered();
    expect(connection.state).toBe("reconnecting");
    expect(connection.since).toBe(Date.parse("2026-12-14T10:00:00Z"));
    vi.setSystemTime(new Date("2026-12-14T10:00:05Z"));
    answered();
    expect(connection.state).toBe("connected");
    expect(connection.asOf).toBe(Date.parse("2026-12-14T10:00:05Z"));
    expect(reloads).toHaveLength(1);
    answered(); // already connected: nothing to catch up
    expect(reloads).toHaveLength(1);
    off();
  });
});
