"""Lumped-vortex panel method for the navigation field (paper section 2.1, Eq. 1-11).

Each boundary is a polyline of nodes cut into panels.  Panel j carries one point vortex of
unknown strength ``gamma_j`` at 1/4 of its length and one collocation point at 3/4
(Katz & Plotkin's lumped-vortex element; signs in :mod:`flowform.conventions`).  The field is

    V(p) = V_inf + V_source(p) + V_sink(p) + sum_j gamma_j * q_j(p)                (Eq. 11)

where ``q_j`` is the velocity induced by a unit clockwise vortex at panel j (Eq. 4).  No flow
through the boundary at every collocation point ``c_i`` with normal ``n_i`` gives the N x N
system (Eq. 7-10)

    sum_j [q_j(c_i) . n_i] gamma_j = -(V_inf + V_source + V_sink)(c_i) . n_i

solved once for all obstacles together.  For a flat plate this element gives the exact total
circulation ``pi c U sin(a)`` for any number of panels.

Velocity evaluation uses the complex form ``u - i v = (i / 2 pi) sum_j gamma_j / (z - z_j)``
in blocks of points, so memory stays bounded for any number of points.  A vortex, source or
sink evaluated exactly at its own position contributes zero instead of infinity; near them the
field is unbounded, and the navigation layer bounds what it takes from it.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Sequence

import numpy as np
import scipy.linalg

#: Point-singularity pairs per block in the direct sum (fits in cache; tuned on 2 cores).
BLOCK_PAIRS = 1 << 16
#: Terms of the far-field (Laurent) expansion of one boundary's vortices.  Used only at
#: distances over 2x the boundary's radius, where the truncation error is below 2^-48.
EXPANSION_TERMS = 48
#: Below this many point-singularity pairs the direct sum is cheaper than any expansion.
DIRECT_PAIRS = 1 << 14

Point = tuple[float, float]


#: Up to this many panels the condition number is the exact 2-norm one (an SVD: about 10 ms
#: here); above, LAPACK's 1-norm estimate.
EXACT_CONDITION_PANELS = 256


def _to_complex(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=float)
    return pts[..., 0] + 1j * pts[..., 1]


def _direct_sum(z: np.ndarray, zs: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """sum_k weights_k / (z - zs_k) for every z, in blocks; a term at its own pole is 0."""
    out = np.zeros(len(z), dtype=complex)
    if len(zs) == 0:
        return out
    x_s, y_s = zs.real, zs.imag
    block = max(1, BLOCK_PAIRS // len(zs))
    for lo in range(0, len(z), block):
        zb = z[lo : lo + block]
        dx = zb.real[:, None] - x_s
        dy = zb.imag[:, None] - y_s
        r2 = dx * dx + dy * dy
        with np.errstate(divide="ignore"):
            inv = np.reciprocal(r2)
        inv[r2 == 0.0] = 0.0
        # 1 / (dx + i dy) = (dx - i dy) / r2
        out[lo : lo + block] = (dx * inv) @ weights - 1j * ((dy * inv) @ weights)
    return out


class _FarField:
    """Laurent expansion of one group of poles about its centre:

    sum_k w_k / (z - z_k) = sum_m a_m / (z - c)^(m+1),  a_m = sum_k w_k (z_k - c)^m,
    valid for |z - c| > max_k |z_k - c| =: r; we use it only for |z - c| > 2 r.
    """

    def __init__(self, zs: np.ndarray, weights: np.ndarray) -> None:
        self.center = zs.mean()
        offsets = zs - self.center
        self.radius = float(np.max(np.abs(offsets)))
        powers = offsets[None, :] ** np.arange(EXPANSION_TERMS)[:, None]
        self.moments = powers @ weights

    def evaluate(self, z: np.ndarray) -> np.ndarray:
        inv = 1.0 / (z - self.center)
        acc = np.full(len(z), self.moments[-1])
        for a_m in self.moments[-2::-1]:
            acc = acc * inv + a_m
        return acc * inv


class PanelField:
    """Potential-flow field of a free stream, sources, sinks and lumped-vortex panels.

    Args:
        boundaries: list of (K+1, 2) node arrays; a closed boundary repeats its first node last
            and is ordered counter-clockwise (see :mod:`flowform.conventions`).
        free_stream: uniform velocity (u, v), m/s.
        sources: ``[((x, y), sigma), ...]`` with ``sigma >= 0`` (volume flux, m^2/s).
        sinks: ``[((x, y), mu), ...]`` with ``mu >= 0``.
        body_velocities: per boundary, the velocity (u, v) of a rigidly translating body
            (default: all at rest); see :meth:`moved`.
        influence: the influence matrix of these boundaries, if already known (:meth:`moved`).

    Attributes:
        strengths: (N,) vortex strengths gamma_j, clockwise positive, in panel order
            (boundary by boundary).
        vortex_points, collocation_points, normals: (N, 2) arrays in the same order.
        panel_slices: one slice per boundary into the (N,) arrays.
        boundaries: the node arrays as given.
        condition_number: condition number of the influence matrix, computed on first use:
            the exact 2-norm one (an SVD) up to EXACT_CONDITION_PANELS panels, above that
            :meth:`condition_estimate` (an SVD of N x N costs about 10 N^3 flops and is not
            interruptible; the estimate is within a factor N of the 2-norm value).

    Every element is a pole of the complex velocity ``w = u - i v``:

        w(z) = (U - i V) + sum_k c_k / (z - z_k)
        c_k = sigma / (2 pi) for a source, -mu / (2 pi) for a sink, i gamma / (2 pi) for a vortex,

    so the field is one weighted sum, evaluated directly near a boundary and by each
    boundary's far-field expansion away from it.
    """

    def __init__(
        self,
        boundaries: Sequence[np.ndarray],
        free_stream: Point = (0.0, 0.0),
        sources: Sequence[tuple[Point, float]] = (),
        sinks: Sequence[tuple[Point, float]] = (),
        body_velocities: Sequence[Point] | None = None,
        influence: np.ndarray | None = None,
    ) -> None:
        starts, ends, slices = [], [], []
        count = 0
        for k, nodes in enumerate(boundaries):
            nodes = np.asarray(nodes, dtype=float)
            if nodes.ndim != 2 or nodes.shape[1] != 2 or len(nodes) < 2:
                raise ValueError(f"boundary {k}: need a (K+1, 2) node array, got {nodes.shape}")
            starts.append(nodes[:-1])
            ends.append(nodes[1:])
            slices.append(slice(count, count + len(nodes) - 1))
            count += len(nodes) - 1
        a = np.concatenate(starts) if starts else np.zeros((0, 2))
        b = np.concatenate(ends) if ends else np.zeros((0, 2))
        tangent = b - a
        length = np.hypot(tangent[:, 0], tangent[:, 1])
        if np.any(length == 0.0):
            raise ValueError("a boundary has a zero-length panel (repeated node)")

        self.free_stream = np.asarray(free_stream, dtype=float)
        self.sources = [(np.asarray(p, dtype=float), float(s)) for p, s in sources]
        self.sinks = [(np.asarray(p, dtype=float), float(s)) for p, s in sinks]
        self.panel_slices = slices
        self.vortex_points = a + 0.25 * tangent
        self.collocation_points = a + 0.75 * tangent
        self.normals = np.column_stack([tangent[:, 1], -tangent[:, 0]]) / length[:, None]
        self.panel_lengths = length

        # Background poles (sources and sinks) and the vortex poles.
        self._w_inf = complex(self.free_stream[0], -self.free_stream[1])
        self._z_bg = np.array([_to_complex(p) for p, _ in self.sources + self.sinks], dtype=complex)
        self._c_bg = np.array(
            [s / (2.0 * np.pi) for _, s in self.sources] + [-s / (2.0 * np.pi) for _, s in self.sinks],
            dtype=complex,
        )
        self._z_vortex = _to_complex(self.vortex_points)

        self.influence_matrix = _normal_influence(self.collocation_points, self.normals, self.vortex_points) \
            if influence is None else influence
        self.boundaries = [np.asarray(nodes, dtype=float) for nodes in boundaries]
        self._lu: tuple | None = None  # LU factors of the influence matrix, made when moved() needs them
        self._solve(body_velocities)

    def _solve(self, body_velocities: Sequence[Point] | None, lu: tuple | None = None) -> None:
        """Vortex strengths from the boundary condition (with ``lu``, the LU factors of an
        unchanged influence matrix), and the poles the field sums."""
        rhs = -np.einsum("ik,ik->i", self.background_velocity(self.collocation_points), self.normals)
        if body_velocities is not None:  # moving bodies: (V - V_b) . n = 0
            for s, (u, v) in zip(self.panel_slices, body_velocities, strict=True):
                rhs[s] += u * self.normals[s, 0] + v * self.normals[s, 1]
        if not len(rhs):
            self.strengths = np.zeros(0)
        elif lu is not None:
            self.strengths = scipy.linalg.lu_solve(lu, rhs)
        else:
            self.strengths = np.linalg.solve(self.influence_matrix, rhs)
        self._c_vortex = self.strengths * (0.5j / np.pi)
        self._z_all = np.concatenate([self._z_bg, self._z_vortex])
        self._c_all = np.concatenate([self._c_bg, self._c_vortex])
        self._far_fields: list[_FarField] | None = None
        self._condition_number: float | None = None

    def moved(self, offsets: Sequence[Point], body_velocities: Sequence[Point]) -> PanelField:
        """This field with boundary b shifted rigidly by ``offsets[b]`` and moving with
        ``body_velocities[b]``: the boundary condition becomes (V - V_b) . n = 0 at every
        collocation point of body b.

        A translation changes neither a body's panels and normals relative to itself nor the
        free stream, sources and sinks, so these are shared with this field.  If no two bodies
        moved relative to each other (one body, or all shifted alike) the influence matrix is
        unchanged too, and its LU factors, computed once, are reused: a solve costs O(N^2).
        Otherwise the matrix is assembled again with the shifted points (at these sizes that
        costs less than the O(N^3) solve that follows it) and solved."""
        body_shift = np.asarray(offsets, dtype=float).reshape(-1, 2)
        shift = body_shift[self._panel_body]
        out = copy.copy(self)
        out.vortex_points = self.vortex_points + shift
        out.collocation_points = self.collocation_points + shift
        out._z_vortex = _to_complex(out.vortex_points)
        out.boundaries = [nodes + o for nodes, o in zip(self.boundaries, body_shift, strict=True)]
        if np.any(body_shift != body_shift[:1]):
            out.influence_matrix = _normal_influence(out.collocation_points, self.normals, out.vortex_points)
            out._lu = None
            out._solve(body_velocities)
        else:
            if self._lu is None:
                self._lu = scipy.linalg.lu_factor(self.influence_matrix)
            out._lu = self._lu
            out._solve(body_velocities, self._lu)
        return out

    @functools.cached_property
    def _panel_body(self) -> np.ndarray:
        """The body of each panel (built once; moved copies share it)."""
        return np.repeat(np.arange(len(self.panel_slices)), [s.stop - s.start for s in self.panel_slices])

    @property
    def _far(self) -> list[_FarField]:
        """Each boundary's far-field expansion, built on the first evaluation at many points."""
        if self._far_fields is None:
            self._far_fields = [_FarField(self._z_vortex[s], self._c_vortex[s]) for s in self.panel_slices]
        return self._far_fields

    @property
    def n_panels(self) -> int:
        return len(self.strengths)

    @property
    def condition_number(self) -> float:
        if self._condition_number is None:
            if not self.n_panels:
                self._condition_number = 1.0
            elif self.n_panels <= EXACT_CONDITION_PANELS:
                self._condition_number = float(np.linalg.cond(self.influence_matrix))
            else:
                self._condition_number = self.condition_estimate()
        return self._condition_number

    def condition_estimate(self) -> float:
        """LAPACK's estimate of the 1-norm condition number ||A||_1 ||A^-1||_1 from an LU
        factorisation (dgetrf + dgecon: O(N^3 / 3), a third of one solve's work and far less
        than an SVD); infinity for a singular matrix.  kappa_1 / N <= kappa_2 <= N kappa_1."""
        a = self.influence_matrix
        if not len(a):
            return 1.0
        lu, _, info = scipy.linalg.lapack.dgetrf(a)
        if info > 0 or not np.all(np.isfinite(lu)):
            return float("inf")
        rcond, info = scipy.linalg.lapack.dgecon(lu, float(np.abs(a).sum(axis=0).max()), norm="1")
        return 1.0 / rcond if info == 0 and rcond > 0 else float("inf")

    def circulations(self) -> np.ndarray:
        """Total clockwise circulation of each boundary (sum of its gamma_j)."""
        return np.array([self.strengths[s].sum() for s in self.panel_slices])

    def background_velocity(self, points: np.ndarray) -> np.ndarray:
        """Free stream + sources + sinks at (M, 2) points (Eq. 2-3), without the vortices."""
        z = np.atleast_1d(_to_complex(points))
        return _from_w(self._w_inf + _direct_sum(z, self._z_bg, self._c_bg))

    def velocity(self, points: np.ndarray) -> np.ndarray:
        """Field velocity (Eq. 11) at (M, 2) points -> (M, 2); a (2,) point gives (2,)."""
        pts = np.asarray(points, dtype=float)
        z = np.atleast_1d(_to_complex(pts))
        if len(z) * len(self._z_all) <= DIRECT_PAIRS:
            w = self._w_inf + _direct_sum(z, self._z_all, self._c_all)
        else:
            w = self._w_inf + _direct_sum(z, self._z_bg, self._c_bg)
            for s, far in zip(self.panel_slices, self._far, strict=True):
                is_far = np.abs(z - far.center) > 2.0 * far.radius
                w[is_far] += far.evaluate(z[is_far])
                near = ~is_far
                w[near] += _direct_sum(z[near], self._z_vortex[s], self._c_vortex[s])
        vel = _from_w(w)
        return vel[0] if pts.ndim == 1 else vel


def _normal_influence(collocation: np.ndarray, normals: np.ndarray, vortices: np.ndarray) -> np.ndarray:
    """Influence matrix block (Eq. 7-10): normal velocity at collocation point i of a unit
    clockwise vortex j, Re(w n) with w = i / (2 pi (c_i - z_j)) and n = n_x + i n_y.
    Expanded in reals: (n_x dy - n_y dx) / (2 pi r^2), with (dx, dy) = c_i - z_j."""
    dx = collocation[:, :1] - vortices[:, 0]
    dy = collocation[:, 1:] - vortices[:, 1]
    r2 = dx * dx
    r2 += dy * dy
    r2 *= 2.0 * np.pi
    dy *= normals[:, :1]
    dx *= normals[:, 1:]
    dy -= dx
    dy /= r2
    return dy


def _from_w(w: np.ndarray) -> np.ndarray:
    """(u, v) from the complex velocity w = u - i v."""
    return np.column_stack([w.real, -w.imag])


def circle_nodes(center: Point, radius: float, n_panels: int) -> np.ndarray:
    """(N+1, 2) counter-clockwise nodes of a circle cut into N equal panels, closed."""
    angles = np.linspace(0.0, 2.0 * np.pi, n_panels + 1)
    nodes = np.asarray(center, dtype=float) + radius * np.column_stack([np.cos(angles), np.sin(angles)])
    nodes[-1] = nodes[0]
    return nodes
