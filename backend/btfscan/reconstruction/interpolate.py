"""The image for any (light, view) from sampled pairs, interpolated as a BTF renderer does it.

Views first: the sampled view directions are triangulated on the sphere (spherical Delaunay) and a view is
the barycentric blend of the three views of its triangle. Then, for each of those views, the lights sampled
with it are triangulated the same way and blended. The image at (l, v) is

    sum over views i of w_i(v) * sum over lights j of view i of w_ij(l) * I(l_ij, v_i),

which reproduces every sample exactly (at a vertex a barycentric weight is 1) and is continuous in both
directions (barycentric weights are continuous across triangle edges, and each view's blend is continuous).

On the sphere (`SphereTriangulation`): the spherical Delaunay triangulation of points on a sphere is their
convex hull. The sampled directions fill the upper hemisphere only, so they are mirrored below the horizon
(z -> -z) and the hull of both is taken; a direction's triangle is the hull facet its ray leaves through, and
its weights are the gnomonic barycentric coordinates there (the facet's barycentric coordinates of the point
where the ray meets it). What happens where the samples give no triangle:

- outside the convex hull of the sampled directions (beyond the outermost ring, towards the horizon), the
  triangles reach the mirrored points, which carry their originals' images: the outermost samples extend
  to the horizon unchanged (clamping at the edge, continuously);
- if the directions (with their mirrors) do not surround the normal (all on one side, e.g. only phi in
  [0, 90), or two directions), eight horizon directions are added, each carrying its nearest sample's image: outside the
  sampled region the nearest samples extend;
- directions that lie on one great circle with their mirrors (only in-plane phi = 0/180 ones, or one
  azimuth) are blended along that circle by the angle of the direction's projection onto the circle's plane;
  that angle is undefined at the circle's poles, so beyond FADE (60 deg) from the circle the blend fades
  into the sample nearest the normal, which it reaches at the poles: continuous everywhere;
- one direction: its image everywhere.

A view sampled with too few lights gets the same rules over its lights (one light: that image for every
light direction).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull, QhullError

from btfscan.geometry import Direction
from btfscan.imaging import Image

Vectors = NDArray[np.float64]
HORIZON_GHOSTS = 8  # directions added on the horizon when the samples do not surround the normal
EPS = 1e-12
CHUNK = 8192  # directions per block when finding triangles (a block x facets matrix is built)
FADE = 60.0  # degrees from a great circle of samples beyond which the blend fades into one sample


def unit(theta_deg: NDArray[np.float64], phi_deg: NDArray[np.float64]) -> Vectors:
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1)


class SphereTriangulation:
    """Barycentric weights over the spherical Delaunay triangulation of directions on the upper hemisphere.

    `weights(d)` gives, for each unit vector d (q, 3), three indices into the directions and their weights
    (non-negative, summing to 1; unused slots have weight 0).
    """

    def __init__(self, vectors: Vectors) -> None:
        points = np.asarray(vectors, dtype=np.float64).reshape(-1, 3)
        if len(points) == 0:
            raise ValueError("no directions to interpolate between")
        self.points = points
        self.kind = "point"
        if len(points) == 1:
            return
        above = points[:, 2] > 1e-9
        mirrored = points[above] * np.array([1.0, 1.0, -1.0])
        nodes = np.concatenate([points, mirrored])
        owner = np.concatenate([np.arange(len(points)), np.flatnonzero(above)])
        plane = _great_circle(nodes)
        if plane is not None:
            self.kind = "circle"
            e1, e2 = plane
            angles = np.arctan2(nodes @ e2, nodes @ e1)
            order = np.argsort(angles)
            self._circle = (e1, e2, angles[order], owner[order])
            self._top = int(np.argmax(points[:, 2]))
            return
        try:
            hull: ConvexHull | None = ConvexHull(nodes)
        except QhullError:  # flat (two directions and their mirrors lie in one vertical plane)
            hull = None
        if hull is None or not np.all(hull.equations[:, 3] < -1e-9):  # the normal is not surrounded: ghosts
            phis = np.arange(HORIZON_GHOSTS) * (2 * np.pi / HORIZON_GHOSTS)
            ghosts = np.stack([np.cos(phis), np.sin(phis), np.zeros_like(phis)], axis=1)
            nearest = np.argmax(ghosts @ points.T, axis=1)
            nodes = np.concatenate([nodes, ghosts])
            owner = np.concatenate([owner, nearest])
            hull = ConvexHull(nodes)
        self.kind = "hull"
        self._normals = hull.equations[:, :3] / -hull.equations[:, 3:4]  # ray exit: the largest d . normal
        corners = nodes[hull.simplices]  # (facets, 3 corners, 3)
        self._inverse = np.linalg.inv(np.transpose(corners, (0, 2, 1)))  # solves [A B C] lambda = d
        self._owner = owner[hull.simplices]

    def weights(self, d: Vectors) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        d = np.asarray(d, dtype=np.float64).reshape(-1, 3)
        index = np.zeros((len(d), 3), dtype=np.intp)
        w = np.zeros((len(d), 3))
        if self.kind == "point":
            w[:, 0] = 1.0
            return index, w
        if self.kind == "circle":
            e1, e2, angles, owner = self._circle
            x, y = d @ e1, d @ e2
            a = np.arctan2(y, x)
            n = len(angles)
            hi = np.searchsorted(angles, a) % n  # the neighbours around the circle (wrapping)
            lo = (hi - 1) % n
            span = (angles[hi] - angles[lo]) % (2 * np.pi)
            into = (a - angles[lo]) % (2 * np.pi)
            t = np.where(span > EPS, into / np.where(span > EPS, span, 1.0), 0.0)
            on = np.clip(np.hypot(x, y) / np.cos(np.radians(FADE)), 0.0, 1.0)  # 1 within FADE of the circle
            index[:, 0], index[:, 1], index[:, 2] = owner[lo], owner[hi], self._top
            w[:, 0], w[:, 1], w[:, 2] = on * (1.0 - t), on * t, 1.0 - on
        else:
            for s in range(0, len(d), CHUNK):
                block = d[s : s + CHUNK]
                facet = np.argmax(block @ self._normals.T, axis=1)
                lam = np.einsum("qij,qj->qi", self._inverse[facet], block)
                for r in np.flatnonzero(lam.min(axis=1) < -1e-9):  # a tie between facets went to a wrong one
                    every = self._inverse @ block[r]  # (facets, 3): the ray's coordinates in every facet
                    facet[r] = np.argmax(every.min(axis=1))  # the facet the ray passes through most inside
                    lam[r] = every[facet[r]]
                lam = np.maximum(lam, 0.0)
                w[s : s + CHUNK] = lam / lam.sum(axis=1, keepdims=True)
                index[s : s + CHUNK] = self._owner[facet]
        w[w < EPS] = 0.0  # at a vertex the others are rounding noise: exactly that sample
        w /= w.sum(axis=1, keepdims=True)
        return index, w


def _great_circle(nodes: Vectors) -> tuple[Vectors, Vectors] | None:
    """An orthonormal basis of the plane through the origin all nodes lie in, or None if there is none."""
    _, s, vt = np.linalg.svd(nodes, full_matrices=True)
    if len(s) < 3 or s[2] < 1e-9 * max(s[0], 1.0):
        return vt[0], vt[1]
    return None


class BTFInterpolator:
    """The image at any (light, view) from sampled (light, view) pairs and their images (module docstring).

    Parameters
    ----------
    pairs
        The sampled (light, view) directions; views are grouped when their angles agree to 1e-6 deg.
    images
        Their images, all of one shape (a list, or one array of them, which is then shared, not copied).
    """

    def __init__(
        self, pairs: Sequence[tuple[Direction, Direction]], images: Sequence[Image] | NDArray[np.float32]
    ) -> None:
        if len(pairs) != len(images) or not len(pairs):
            raise ValueError(f"{len(pairs)} pairs and {len(images)} images: need one image per pair, at least one")
        if isinstance(images, np.ndarray):  # already one array (a dense scan's): used as it is, not copied
            self.images = np.asarray(images, dtype=np.float32)
        else:
            shapes = {im.shape for im in images}
            if len(shapes) != 1:
                raise ValueError(f"the images differ in size: {sorted(shapes)}")
            self.images = np.stack([np.asarray(im, dtype=np.float32) for im in images])
        groups: dict[tuple[float, float], list[int]] = {}
        for k, (_, view) in enumerate(pairs):
            groups.setdefault((round(view.theta, 6), round(view.phi, 6)), []).append(k)
        self.views = list(groups)
        self.view_mesh = SphereTriangulation(np.array([Direction(t, p).vector() for t, p in self.views]))
        self.samples = [np.array(ks) for ks in groups.values()]  # per view: indices into pairs
        self.light_meshes = [
            SphereTriangulation(np.array([pairs[k][0].vector() for k in ks])) for ks in groups.values()
        ]

    def weights(self, lights: Vectors, views: Vectors) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        """For q (light, view) unit vectors: the 9 samples blended for each and their weights, (q, 9) each."""
        lights = np.asarray(lights, dtype=np.float64).reshape(-1, 3)
        views = np.asarray(views, dtype=np.float64).reshape(-1, 3)
        vi, vw = self.view_mesh.weights(views)
        index = np.zeros((len(views), 9), dtype=np.intp)
        weight = np.zeros((len(views), 9))
        for slot in range(3):
            for v in np.unique(vi[:, slot][vw[:, slot] > 0]):
                rows = np.flatnonzero((vi[:, slot] == v) & (vw[:, slot] > 0))
                li, lw = self.light_meshes[v].weights(lights[rows])
                index[rows, 3 * slot : 3 * slot + 3] = self.samples[v][li]
                weight[rows, 3 * slot : 3 * slot + 3] = vw[rows, slot, None] * lw
        return index, weight

    def image(self, light: Direction, view: Direction) -> Image:
        """The interpolated image (h, w, 3) at one (light, view)."""
        index, weight = self.weights(light.vector()[None], view.vector()[None])
        out = np.zeros(self.images.shape[1:], dtype=np.float64)
        for k, w in zip(index[0], weight[0], strict=True):
            if w > 0:
                out += w * self.images[k]
        return out.astype(np.float32)
