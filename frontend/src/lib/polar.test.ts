import { describe, expect, it } from "vitest";
import { fromXY, toXY, xy } from "./polar";

describe("the flat polar plot", () => {
  it("puts theta on the radius and phi counter-clockwise from +x", () => {
    const [x, y] = toXY({ theta: 60, phi: 90 });
    expect(x).toBeCloseTo(0);
    expect(y).toBeCloseTo(60);
    expect(toXY({ theta: 30, phi: 180 })[0]).toBeCloseTo(-30);
  });
  it("turns a clicked point back into the direction it stands for", () => {
    for (const d of [{ theta: 0, phi: 0 }, { theta: 45, phi: 10 }, { theta: 75, phi: 300 }, { theta: 89.5, phi: 180 }]) {
      const [x, y] = toXY(d);
      expect(fromXY(x, y)).toEqual(d);
    }
  });
  it("gives a trace's coordinates in order", () => {
    const t = xy([{ theta: 10, phi: 0 }, { theta: 20, phi: 270 }]);
    expect(t.x[0]).toBeCloseTo(10);
    expect(t.y[1]).toBeCloseTo(-20);
  });
});
