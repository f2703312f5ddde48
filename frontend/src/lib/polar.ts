// A hemisphere of directions drawn flat: radius = theta, angle = phi (counter-clockwise from +x), on a plain
// x/y scatter, so the dashboard needs only plotly's partial (scatter) bundle; rings every 30 deg, spokes every 45.

export interface Direction {
  theta: number;
  phi: number;
}

export function toXY(d: Direction): [number, number] {
  const p = (d.phi * Math.PI) / 180;
  return [d.theta * Math.cos(p), d.theta * Math.sin(p)];
}

/** The direction a point of the plot stands for (a click), phi in [0, 360). */
export function fromXY(x: number, y: number): Direction {
  const theta = Math.hypot(x, y);
  const phi = theta === 0 ? 0 : ((Math.atan2(y, x) * 180) / Math.PI + 360) % 360;
  return { theta: Math.round(theta * 100) / 100, phi: Math.round(phi * 100) / 100 };
}

/** x and y arrays of a scatter trace through `dirs`. */
export function xy(dirs: Direction[]): { x: number[]; y: number[] } {
  const pts = dirs.map(toXY);
  return { x: pts.map((p) => p[0]), y: pts.map((p) => p[1]) };
}

/** The layout of a polar plot: square, no cartesian axes, rings and spokes as shapes (not traces). */
export function polarLayout(grid: string): object {
  const rings = [30, 60, 90].map((r) => ({
    type: "circle", xref: "x", yref: "y", x0: -r, y0: -r, x1: r, y1: r, line: { color: grid, width: 1 }, layer: "below",
  }));
  const spokes = [0, 45, 90, 135].map((a) => {
    const [x, y] = toXY({ theta: 90, phi: a });
    return { type: "line", xref: "x", yref: "y", x0: -x, y0: -y, x1: x, y1: y, line: { color: grid, width: 1 }, layer: "below" };
  });
  const labels = [
    ...[30, 60, 90].map((r) => ({ x: r * Math.cos(Math.PI / 8), y: r * Math.sin(Math.PI / 8), text: `${r}°`, showarrow: false, font: { size: 10 } })),
    ...[0, 90, 180, 270].map((a) => {
      const [x, y] = toXY({ theta: 102, phi: a });
      return { x, y, text: `φ ${a}°`, showarrow: false, font: { size: 10 } };
    }),
  ];
  const axis = { visible: false, range: [-110, 110], fixedrange: true };
  return {
    xaxis: { ...axis },
    yaxis: { ...axis, scaleanchor: "x" },
    shapes: [...rings, ...spokes],
    annotations: labels,
    showlegend: false,
    hovermode: "closest",
  };
}
