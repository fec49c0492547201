"""Shortest paths in the shrunk water at chart scale: a constrained Delaunay triangulation searched any-angle.

Method. The shrunk water (a polygon with holes, or several) is triangulated once with shapely's constrained
Delaunay triangulation (GEOS; no Steiner points, so every mesh vertex is a vertex of the water). A route is
found on that mesh by Polyanya (Cui, Harabor & Grastien, IJCAI 2017): an A* over search nodes (root point,
interval of a mesh edge, triangle behind it) whose successors are the parts of the next triangle's edges seen
from the root (the root is kept) and the parts hidden behind a reflex corner at the interval's end (the root
moves to that corner). Its heuristic (root -> interval -> target, the target reflected when on the root's side)
never overestimates, so the first target popped is the exact Euclidean shortest path in the triangulated
water: no visibility graph is built, and set-up is the triangulation, its adjacency and a point-location grid.

Why this and not the others (the coast of benchmarks/water_bench.py --nav: 5 000 vertices, 200 islands, a
shrunk water of ~13 000 vertices of which ~11 000 are reflex, the rounded corners' arcs):
- the pairwise visibility graph (`covers` of every node pair) is O(n^3): 499 vertices took ~500 s / 1.7 GB;
- a sweep-built (reduced) visibility graph is O(n^2 log n) to build and holds up to O(n^2) edges: with
  ~11 000 reflex nodes, tens of millions of candidate pairs, far beyond a 2 s set-up; and each query still
  needs a visibility computation from the boat and the goal;
- a triangulation with A* over triangles and a funnel pass is as fast per query but not exact: the channel
  the triangle search picks can go round the wrong side of an island, with no bound on the error. Polyanya
  runs on the same mesh and returns the exact shortest path (checked against the visibility graph in
  tests/engine/test_navigation.py);
- the `triangle` package (Shewchuk's Triangle) triangulates about 6x faster (0.02 s against 0.12 s of CPU
  on that coast), but its licence forbids commercial use without a separate licence, and shapely >= 2.1,
  kept already, does the same constrained triangulation.
The search kernels are numba (cache=True), one call per fleet: point location on a uniform grid, the
straight-segment test as a walk through the triangles, and the search itself.

Exactness is in the triangulated water: the shrunk water with its arcs as chords (`Water.nav`). Path
vertices are then pushed `margin` further from land along each corner's bisector (see Water).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.polygon import orient

from rsv_engine import _jit

__all__ = ["FieldStore", "NavMesh", "assemble_paths", "field_chains"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

NUDGE = 1e-7  # a located point is moved this fraction of the way to its triangle's centroid (no degenerate rays)
EPS = 1e-9


_njit = _jit.njit  # the engine's one numba set-up (flags, on-disk cache); the group is registered below


# ----------------------------------------------------------------------------------------- geometry kernels


@_njit
def _cross(ax, ay, bx, by):  # type: ignore[no-untyped-def]
    return ax * by - ay * bx


@_njit
def _ray_hit(rx, ry, dx, dy, x0, y0, x1, y1):  # type: ignore[no-untyped-def]
    """u in [0, 1] where the line r + s d meets segment (x0, y0) -> (x1, y1)."""
    den = dx * (y1 - y0) - dy * (x1 - x0)
    if den == 0.0:
        return 0.0
    u = (dx * (ry - y0) - dy * (rx - x0)) / den
    return min(max(u, 0.0), 1.0)


@_njit
def _locate(V, T, gx0, gy0, gcell, gnx, gny, gstart, gtri, px, py):  # type: ignore[no-untyped-def]
    """Index of the triangle containing (px, py) (the best within a small tolerance), or -1."""
    ix = int((px - gx0) / gcell)
    iy = int((py - gy0) / gcell)
    if ix < 0 or iy < 0 or ix >= gnx or iy >= gny:
        return -1
    c = iy * gnx + ix
    best, best_t = -1e300, -1
    # A triangle holding the point deeper than the signed distances' rounding (~1e-16 of the coordinates) is
    # the only one whose worst edge distance is positive (triangles do not overlap): it is the answer whatever
    # the other candidates, so the scan stops there; and a candidate stops as soon as it cannot beat the best.
    sure = 1e-9 * (1.0 + abs(px) + abs(py))
    for q in range(gstart[c], gstart[c + 1]):
        t = gtri[q]
        worst = 1e300
        for k in range(3):
            a = T[t, k]
            b = T[t, (k + 1) % 3]
            ex, ey = V[b, 0] - V[a, 0], V[b, 1] - V[a, 1]
            ln = np.sqrt(ex * ex + ey * ey)
            s = _cross(ex, ey, px - V[a, 0], py - V[a, 1]) / max(ln, 1e-300)  # signed distance, + inside
            worst = min(worst, s)
            if worst <= best:
                break
        if worst > best:
            best, best_t = worst, t
            if best > sure:
                break
    if best < -1e-6:
        return -1
    return best_t


@_njit
def _locate_many(V, T, gx0, gy0, gcell, gnx, gny, gstart, gtri, P):  # type: ignore[no-untyped-def]
    """(N,) triangle of each point and (N, 2) the points nudged into their triangle's interior."""
    n = P.shape[0]
    tri = np.empty(n, dtype=np.int64)
    Q = P.copy()
    for i in range(n):
        t = _locate(V, T, gx0, gy0, gcell, gnx, gny, gstart, gtri, P[i, 0], P[i, 1])
        tri[i] = t
        if t >= 0:
            cx = (V[T[t, 0], 0] + V[T[t, 1], 0] + V[T[t, 2], 0]) / 3.0
            cy = (V[T[t, 0], 1] + V[T[t, 1], 1] + V[T[t, 2], 1]) / 3.0
            Q[i, 0] += NUDGE * (cx - P[i, 0])
            Q[i, 1] += NUDGE * (cy - P[i, 1])
    return tri, Q


@_njit
def _locate_pairs(V, T, NB, gx0, gy0, gcell, gnx, gny, gstart, gtri, P, G):  # type: ignore[no-untyped-def]
    """_locate_many of the starts P and the goals G (N, 2), and _segments_free between them, in one call."""
    tp, pn = _locate_many(V, T, gx0, gy0, gcell, gnx, gny, gstart, gtri, P)
    tg, gn = _locate_many(V, T, gx0, gy0, gcell, gnx, gny, gstart, gtri, G)
    return tp, pn, tg, gn, _segments_free(V, T, NB, tp, pn, tg, gn)


@_njit
def _segment_free(V, T, NB, tp, px, py, tg, gx, gy):  # type: ignore[no-untyped-def]
    """Whether p -> g stays in the mesh: walk the triangles the segment crosses from p's to g's."""
    if tp < 0 or tg < 0:
        return False
    dx, dy = gx - px, gy - py
    t, came = tp, -1
    # each vertex's side of the line, computed once: a triangle shares two vertices with the one before it
    pv0 = pv1 = pv2 = -1
    ps0 = ps1 = ps2 = 0.0
    for _ in range(T.shape[0] + 1):
        if t == tg:
            return True
        v0, v1, v2 = T[t, 0], T[t, 1], T[t, 2]
        s0 = ps0 if v0 == pv0 else (ps1 if v0 == pv1 else (ps2 if v0 == pv2 else
                                                               _cross(dx, dy, V[v0, 0] - px, V[v0, 1] - py)))
        s1 = ps0 if v1 == pv0 else (ps1 if v1 == pv1 else (ps2 if v1 == pv2 else
                                                               _cross(dx, dy, V[v1, 0] - px, V[v1, 1] - py)))
        s2 = ps0 if v2 == pv0 else (ps1 if v2 == pv1 else (ps2 if v2 == pv2 else
                                                               _cross(dx, dy, V[v2, 0] - px, V[v2, 1] - py)))
        pv0, pv1, pv2, ps0, ps1, ps2 = v0, v1, v2, s0, s1, s2
        nxt = -1
        for k in range(3):
            ca = s0 if k == 0 else (s1 if k == 1 else s2)
            cb = s1 if k == 0 else (s2 if k == 1 else s0)
            if ca <= 0.0 and cb > 0.0:  # the line leaves the CCW triangle through edge T[k] -> T[k + 1]
                n = NB[t, k]
                if n != came or came < 0:
                    nxt = n
                    if n < 0:
                        # g may lie before this edge only if it is in t: it is not (t != tg), so land
                        return False
                    break
        if nxt < 0:
            return False
        came, t = t, nxt
    return False


@_njit
def _segments_free(V, T, NB, tp, P, tg, G):  # type: ignore[no-untyped-def]
    n = P.shape[0]
    out = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        out[i] = _segment_free(V, T, NB, tp[i], P[i, 0], P[i, 1], tg[i], G[i, 0], G[i, 1])
    return out


# ----------------------------------------------------------------------------------------- Polyanya


@_njit
def _heap_push(hf, hi, size, f, i):  # type: ignore[no-untyped-def]
    j = size
    hf[j] = f
    hi[j] = i
    while j > 0:
        p = (j - 1) >> 1
        if hf[p] <= hf[j]:
            break
        hf[p], hf[j] = hf[j], hf[p]
        hi[p], hi[j] = hi[j], hi[p]
        j = p
    return size + 1


@_njit
def _heap_pop(hf, hi, size):  # type: ignore[no-untyped-def]
    f, i = hf[0], hi[0]
    size -= 1
    hf[0], hi[0] = hf[size], hi[size]
    j = 0
    while True:
        left = 2 * j + 1
        if left >= size:
            break
        c = left
        if left + 1 < size and hf[left + 1] < hf[left]:
            c = left + 1
        if hf[j] <= hf[c]:
            break
        hf[c], hf[j] = hf[j], hf[c]
        hi[c], hi[j] = hi[j], hi[c]
        j = c
    return f, i, size


@_njit
def _h(rx, ry, x1, y1, x2, y2, tx, ty, degenerate):  # type: ignore[no-untyped-def]
    """Lower bound of root -> interval [x1, x2] -> target."""
    if degenerate:
        return np.hypot(tx - rx, ty - ry)
    ex, ey = x2 - x1, y2 - y1
    sr = _cross(ex, ey, rx - x1, ry - y1)
    st = _cross(ex, ey, tx - x1, ty - y1)
    if sr * st > 0.0:  # the target on the root's side: reflect it over the interval's line
        ll = ex * ex + ey * ey
        if ll > 0.0:
            s = 2.0 * st / ll
            tx, ty = tx + s * ey, ty - s * ex
    ca = _cross(x1 - rx, y1 - ry, tx - rx, ty - ry)
    cb = _cross(x2 - rx, y2 - ry, tx - rx, ty - ry)
    if ca <= 0.0 and cb >= 0.0:
        return np.hypot(tx - rx, ty - ry)
    d1 = np.hypot(x1 - rx, y1 - ry) + np.hypot(tx - x1, ty - y1)
    d2 = np.hypot(x2 - rx, y2 - ry) + np.hypot(tx - x2, ty - y2)
    return min(d1, d2)


@_njit
def _search(V, T, NB, NBJ, corner, sx, sy, st, tx, ty, tt,  # type: ignore[no-untyped-def]
            nf, ni, rf, ri, hf, hi, best_g, touched, gstar, pred):
    """Polyanya from s (in triangle st) to t (in tt). Returns (length, last root index, roots used, status):
    status 0 found, 1 unreachable, 2 out of node/root capacity. rf (R, 3) x, y, g; ri (R, 2) vertex, parent.

    Two more modes share the code. tt < 0: the whole water from s (Dijkstra, no target; best_g is left
    holding every corner's geodesic distance and pred its previous corner). gstar of length nv: the exact
    corner -> target distances are known (a field from the target), so a root that reaches corner v ends the
    search there with the final cost g + gstar[v]: only the start's own view is searched."""
    field = tt < 0
    known = gstar.shape[0] > 0
    cap = nf.shape[0]
    rcap = rf.shape[0]
    n_nodes = 0
    n_roots = 1
    n_touched = 0
    size = 0
    rf[0, 0], rf[0, 1], rf[0, 2] = sx, sy, 0.0
    ri[0, 0], ri[0, 1] = -1, -1
    if st == tt:
        return np.hypot(tx - sx, ty - sy), 0, 1, 0, 0
    if field:
        tx, ty = sx, sy  # h = |root - s| - ... is not used: h is 0 in a field
    # the start: every edge of its triangle, root s
    for e in range(3):
        n = NB[st, e]
        if n < 0:
            continue
        lv, rv = T[st, (e + 1) % 3], T[st, e]
        x1, y1, x2, y2 = V[lv, 0], V[lv, 1], V[rv, 0], V[rv, 1]
        nf[n_nodes, 0], nf[n_nodes, 1], nf[n_nodes, 2], nf[n_nodes, 3] = x1, y1, x2, y2
        ni[n_nodes, 0], ni[n_nodes, 1], ni[n_nodes, 2], ni[n_nodes, 3], ni[n_nodes, 4] = 0, n, NBJ[st, e], lv, rv
        size = _heap_push(hf, hi, size, 0.0 if field else _h(sx, sy, x1, y1, x2, y2, tx, ty, False), n_nodes)
        n_nodes += 1
    status = 1
    found_len, found_root = np.inf, -1
    s_root = np.empty(6, dtype=np.int64)
    s_edge = np.empty(6, dtype=np.int64)
    s_pt = np.empty((6, 4))
    s_v = np.empty((6, 2), dtype=np.int64)
    while size > 0:
        f, nid, size = _heap_pop(hf, hi, size)
        root = ni[nid, 0]
        t = ni[nid, 1]
        rx, ry, g = rf[root, 0], rf[root, 1], rf[root, 2]
        rvx = ri[root, 0]
        if rvx >= 0 and g > best_g[rvx] + EPS:
            continue  # a shorter way to this corner was found after this node was pushed
        if t < 0:  # a final node: the first popped is the shortest
            found_len, found_root, status = f, root, 0
            break
        if n_nodes + 8 > cap or size + 8 > cap or n_roots + 2 > rcap:
            status = 2
            break
        k = ni[nid, 2]
        av, bv = ni[nid, 3], ni[nid, 4]
        ax, ay, bx, by = nf[nid, 0], nf[nid, 1], nf[nid, 2], nf[nid, 3]
        A = T[t, k]
        B = T[t, (k + 1) % 3]
        C = T[t, (k + 2) % 3]
        Ax, Ay, Bx, By, Cx, Cy = V[A, 0], V[A, 1], V[B, 0], V[B, 1], V[C, 0], V[C, 1]
        degenerate = rvx == A or rvx == B
        # successors as (root, edge of t, left point, right point, left vertex, right vertex)
        m = 0
        if t == tt:  # the target's triangle: a final node if the target is seen from the root or a corner
            fin_root, fin_cost = -1, np.inf
            if degenerate:
                fin_root, fin_cost = root, g + np.hypot(tx - rx, ty - ry)
            else:
                ca = _cross(ax - rx, ay - ry, tx - rx, ty - ry)
                cb = _cross(bx - rx, by - ry, tx - rx, ty - ry)
                if ca <= 0.0 and cb >= 0.0:
                    fin_root, fin_cost = root, g + np.hypot(tx - rx, ty - ry)
                elif ca > 0.0 and av == A and corner[A]:
                    g2 = g + np.hypot(Ax - rx, Ay - ry)
                    if g2 <= best_g[A] + EPS:
                        if best_g[A] == np.inf:
                            touched[n_touched] = A
                            n_touched += 1
                        best_g[A] = min(best_g[A], g2)
                        rf[n_roots, 0], rf[n_roots, 1], rf[n_roots, 2] = Ax, Ay, g2
                        ri[n_roots, 0], ri[n_roots, 1] = A, root
                        fin_root, fin_cost = n_roots, g2 + np.hypot(tx - Ax, ty - Ay)
                        n_roots += 1
                elif cb < 0.0 and bv == B and corner[B]:
                    g2 = g + np.hypot(Bx - rx, By - ry)
                    if g2 <= best_g[B] + EPS:
                        if best_g[B] == np.inf:
                            touched[n_touched] = B
                            n_touched += 1
                        best_g[B] = min(best_g[B], g2)
                        rf[n_roots, 0], rf[n_roots, 1], rf[n_roots, 2] = Bx, By, g2
                        ri[n_roots, 0], ri[n_roots, 1] = B, root
                        fin_root, fin_cost = n_roots, g2 + np.hypot(tx - Bx, ty - By)
                        n_roots += 1
            if fin_root >= 0:
                ni[n_nodes, 0], ni[n_nodes, 1] = fin_root, -1
                size = _heap_push(hf, hi, size, fin_cost, n_nodes)
                n_nodes += 1
        if degenerate:
            # the root is a vertex of t: all of t is seen from it; go on through the edge(s) not at the root
            e_far = (k + 1) % 3 if rvx == A else (k + 2) % 3
            e_fan = (k + 2) % 3 if rvx == A else (k + 1) % 3
            for e in (e_far, e_fan):
                lv, rv = T[t, (e + 1) % 3], T[t, e]
                s_root[m], s_edge[m] = root, e
                s_pt[m, 0], s_pt[m, 1], s_pt[m, 2], s_pt[m, 3] = V[lv, 0], V[lv, 1], V[rv, 0], V[rv, 1]
                s_v[m, 0], s_v[m, 1] = lv, rv
                m += 1
        else:
            sa = _cross(ax - rx, ay - ry, Cx - rx, Cy - ry)
            sb = _cross(bx - rx, by - ry, Cx - rx, Cy - ry)
            # where the rays root -> a and root -> b meet the far edges (left edge A -> C, right edge C -> B)
            a_left = sa < 0.0
            if a_left:
                u = _ray_hit(rx, ry, ax - rx, ay - ry, Ax, Ay, Cx, Cy)
                apx, apy = Ax + u * (Cx - Ax), Ay + u * (Cy - Ay)
                apv = A if u <= 1e-12 else (C if u >= 1.0 - 1e-12 else -1)
            else:
                u = _ray_hit(rx, ry, ax - rx, ay - ry, Cx, Cy, Bx, By)
                apx, apy = Cx + u * (Bx - Cx), Cy + u * (By - Cy)
                apv = C if u <= 1e-12 else (B if u >= 1.0 - 1e-12 else -1)
            b_left = sb <= 0.0
            if b_left:
                u = _ray_hit(rx, ry, bx - rx, by - ry, Ax, Ay, Cx, Cy)
                bpx, bpy = Ax + u * (Cx - Ax), Ay + u * (Cy - Ay)
                bpv = A if u <= 1e-12 else (C if u >= 1.0 - 1e-12 else -1)
            else:
                u = _ray_hit(rx, ry, bx - rx, by - ry, Cx, Cy, Bx, By)
                bpx, bpy = Cx + u * (Bx - Cx), Cy + u * (By - Cy)
                bpv = C if u <= 1e-12 else (B if u >= 1.0 - 1e-12 else -1)
            eL, eR = (k + 2) % 3, (k + 1) % 3
            # observable: same root
            if a_left and not b_left:
                s_root[m], s_edge[m] = root, eL
                s_pt[m, 0], s_pt[m, 1], s_pt[m, 2], s_pt[m, 3] = apx, apy, Cx, Cy
                s_v[m, 0], s_v[m, 1] = apv, C
                m += 1
                s_root[m], s_edge[m] = root, eR
                s_pt[m, 0], s_pt[m, 1], s_pt[m, 2], s_pt[m, 3] = Cx, Cy, bpx, bpy
                s_v[m, 0], s_v[m, 1] = C, bpv
                m += 1
            elif a_left == b_left:
                s_root[m], s_edge[m] = root, (eL if a_left else eR)
                s_pt[m, 0], s_pt[m, 1], s_pt[m, 2], s_pt[m, 3] = apx, apy, bpx, bpy
                s_v[m, 0], s_v[m, 1] = apv, bpv
                m += 1
            # hidden behind the corner at a: the root moves to A
            if av == A and corner[A] and not a_left:
                g2 = g + np.hypot(Ax - rx, Ay - ry)
                if g2 <= best_g[A] + EPS:
                    if best_g[A] == np.inf:
                        touched[n_touched] = A
                        n_touched += 1
                    if g2 < best_g[A]:
                        pred[A] = rvx
                    best_g[A] = min(best_g[A], g2)
                    rf[n_roots, 0], rf[n_roots, 1], rf[n_roots, 2] = Ax, Ay, g2
                    ri[n_roots, 0], ri[n_roots, 1] = A, root
                    if known:  # the rest of the way from this corner is known: a final node
                        if gstar[A] < np.inf:
                            ni[n_nodes, 0], ni[n_nodes, 1] = n_roots, -1
                            size = _heap_push(hf, hi, size, g2 + gstar[A], n_nodes)
                            n_nodes += 1
                        n_roots += 1
                    else:
                        s_root[m], s_edge[m] = n_roots, eL
                        s_pt[m, 0], s_pt[m, 1], s_pt[m, 2], s_pt[m, 3] = Ax, Ay, Cx, Cy
                        s_v[m, 0], s_v[m, 1] = A, C
                        m += 1
                        s_root[m], s_edge[m] = n_roots, eR
                        s_pt[m, 0], s_pt[m, 1], s_pt[m, 2], s_pt[m, 3] = Cx, Cy, apx, apy
                        s_v[m, 0], s_v[m, 1] = C, apv
                        m += 1
                        n_roots += 1
            # hidden behind the corner at b: the root moves to B
            if bv == B and corner[B] and b_left:
                g2 = g + np.hypot(Bx - rx, By - ry)
                if g2 <= best_g[B] + EPS:
                    if best_g[B] == np.inf:
                        touched[n_touched] = B
                        n_touched += 1
                    if g2 < best_g[B]:
                        pred[B] = rvx
                    best_g[B] = min(best_g[B], g2)
                    rf[n_roots, 0], rf[n_roots, 1], rf[n_roots, 2] = Bx, By, g2
                    ri[n_roots, 0], ri[n_roots, 1] = B, root
                    if known:  # the rest of the way from this corner is known: a final node
                        if gstar[B] < np.inf:
                            ni[n_nodes, 0], ni[n_nodes, 1] = n_roots, -1
                            size = _heap_push(hf, hi, size, g2 + gstar[B], n_nodes)
                            n_nodes += 1
                        n_roots += 1
                    else:
                        s_root[m], s_edge[m] = n_roots, eR
                        s_pt[m, 0], s_pt[m, 1], s_pt[m, 2], s_pt[m, 3] = Cx, Cy, Bx, By
                        s_v[m, 0], s_v[m, 1] = C, B
                        m += 1
                        s_root[m], s_edge[m] = n_roots, eL
                        s_pt[m, 0], s_pt[m, 1], s_pt[m, 2], s_pt[m, 3] = bpx, bpy, Cx, Cy
                        s_v[m, 0], s_v[m, 1] = bpv, C
                        m += 1
                        n_roots += 1
        for j in range(m):
            e = s_edge[j]
            n = NB[t, e]
            if n < 0:
                continue
            x1, y1, x2, y2 = s_pt[j, 0], s_pt[j, 1], s_pt[j, 2], s_pt[j, 3]
            if abs(x2 - x1) + abs(y2 - y1) <= 1e-12:
                continue
            sr = s_root[j]
            qx, qy, qg = rf[sr, 0], rf[sr, 1], rf[sr, 2]
            deg = ri[sr, 0] >= 0 and (ri[sr, 0] == s_v[j, 0] or ri[sr, 0] == s_v[j, 1])
            nf[n_nodes, 0], nf[n_nodes, 1], nf[n_nodes, 2], nf[n_nodes, 3] = x1, y1, x2, y2
            ni[n_nodes, 0], ni[n_nodes, 1], ni[n_nodes, 2] = sr, n, NBJ[t, e]
            ni[n_nodes, 3], ni[n_nodes, 4] = s_v[j, 0], s_v[j, 1]
            size = _heap_push(hf, hi, size, qg + (0.0 if field else _h(qx, qy, x1, y1, x2, y2, tx, ty, deg)),
                              n_nodes)
            n_nodes += 1
    if field:
        return 0.0, -1, n_roots, (2 if status == 2 else 0), n_touched
    for q in range(n_touched):
        best_g[touched[q]] = np.inf
    return found_len, found_root, n_roots, status, 0


@_njit
def _route_many(V, T, NB, NBJ, corner, S, st, G, gt, cap, rcap, gstar, gpred):  # type: ignore[no-untyped-def]
    """Shortest paths for N (start, goal) pairs. Returns lengths (N,), status (N,), the path vertices (mesh
    vertex indices, start side first, start and goal excluded) flattened with offsets (N + 1,)."""
    n = S.shape[0]
    nv = V.shape[0]
    nf = np.empty((cap, 4))
    ni = np.empty((cap, 5), dtype=np.int64)
    rf = np.empty((rcap, 3))
    ri = np.empty((rcap, 2), dtype=np.int64)
    hf = np.empty(cap)
    hi = np.empty(cap, dtype=np.int64)
    best_g = np.full(nv, np.inf)
    touched = np.empty(rcap, dtype=np.int64)
    pred = np.full(nv, -1, dtype=np.int64)
    length = np.full(n, np.inf)
    status = np.ones(n, dtype=np.int64)
    verts = np.empty(0, dtype=np.int64)
    chains = []
    for i in range(n):
        if st[i] < 0 or gt[i] < 0:
            chains.append(np.empty(0, dtype=np.int64))
            continue
        ln, last, _, stt, _ = _search(V, T, NB, NBJ, corner, S[i, 0], S[i, 1], st[i], G[i, 0], G[i, 1], gt[i],
                                      nf, ni, rf, ri, hf, hi, best_g, touched, gstar, pred)
        status[i] = stt
        chain = np.empty(0, dtype=np.int64)
        if stt == 0:
            length[i] = ln
            c = 0
            r = last
            while r > 0:
                c += 1
                r = ri[r, 1]
            tail = 0
            if gstar.shape[0] > 0 and last > 0:  # the corners from the last root to the goal, from the field
                v = gpred[ri[last, 0]]
                while v >= 0 and tail < nv:
                    tail += 1
                    v = gpred[v]
            chain = np.empty(c + tail, dtype=np.int64)
            r = last
            while r > 0:
                c -= 1
                chain[c] = ri[r, 0]
                r = ri[r, 1]
            if tail:
                j = c + (chain.shape[0] - tail)
                v = gpred[ri[last, 0]]
                while v >= 0 and j < chain.shape[0]:
                    chain[j] = v
                    j += 1
                    v = gpred[v]
        chains.append(chain)
    off = np.zeros(n + 1, dtype=np.int64)
    for i in range(n):
        off[i + 1] = off[i] + chains[i].shape[0]
    verts = np.empty(off[n], dtype=np.int64)
    for i in range(n):
        verts[off[i]:off[i + 1]] = chains[i]
    return length, status, verts, off


@_njit
def _field(V, T, NB, NBJ, corner, gx, gy, gtri, cap, rcap):  # type: ignore[no-untyped-def]
    """Geodesic distance from g to every corner (inf where unreached) and each corner's previous corner
    (-1: seen from g itself); status 2 when the capacity ran out."""
    nv = V.shape[0]
    nf = np.empty((cap, 4))
    ni = np.empty((cap, 5), dtype=np.int64)
    rf = np.empty((rcap, 3))
    ri = np.empty((rcap, 2), dtype=np.int64)
    hf = np.empty(cap)
    hi = np.empty(cap, dtype=np.int64)
    best_g = np.full(nv, np.inf)
    touched = np.empty(rcap, dtype=np.int64)
    pred = np.full(nv, -1, dtype=np.int64)
    _, _, _, status, _ = _search(V, T, NB, NBJ, corner, gx, gy, gtri, gx, gy, -1, nf, ni, rf, ri, hf, hi, best_g,
                                 touched, np.empty(0), pred)
    return best_g, pred, status


@_njit
def _route_field(V, T, NB, NBJ, corner, gx0, gy0, gcell, gnx, gny, gstart, gtri,  # type: ignore[no-untyped-def]
                 bisector, P, tp, gx, gy, tg, gstar, gpred, cache_v, cache_p, reuse, cap, rcap):
    """First corner (N,) of the shortest route of each start P (located, nudged) to the field's goal, -1 where
    unreachable. A triangle's cached corner (found by a search from cache_p) is kept for a start that still
    sees it while twice its distance from cache_p stays under `reuse` x the route's length (the route is then
    within that fraction of the shortest); otherwise the start's own view is searched and the cache updated."""
    n = P.shape[0]
    nv = V.shape[0]
    first = np.full(n, -1, dtype=np.int64)
    # the search's work arrays, allocated at the first cache miss only
    nf = np.empty((1, 4))
    ni = np.empty((1, 5), dtype=np.int64)
    rf = np.empty((1, 3))
    ri = np.empty((1, 2), dtype=np.int64)
    hf = np.empty(1)
    hi = np.empty(1, dtype=np.int64)
    best_g = np.empty(1)
    touched = np.empty(1, dtype=np.int64)
    pred = np.empty(1, dtype=np.int64)
    for i in range(n):
        t = tp[i]
        if t < 0:
            continue
        px, py = P[i, 0], P[i, 1]
        v = cache_v[t]
        if v >= 0:
            moved = np.hypot(px - cache_p[t, 0], py - cache_p[t, 1])
            vx, vy = V[v, 0], V[v, 1]
            total = np.hypot(vx - px, vy - py) + gstar[v]
            if 2.0 * moved <= reuse * total:
                qx, qy = vx + 1e-6 * bisector[v, 0], vy + 1e-6 * bisector[v, 1]
                tq = _locate(V, T, gx0, gy0, gcell, gnx, gny, gstart, gtri, qx, qy)
                if tq >= 0 and _segment_free(V, T, NB, t, px, py, tq, qx, qy):
                    first[i] = v
                    continue
        if nf.shape[0] == 1:
            nf = np.empty((cap, 4))
            ni = np.empty((cap, 5), dtype=np.int64)
            rf = np.empty((rcap, 3))
            ri = np.empty((rcap, 2), dtype=np.int64)
            hf = np.empty(cap)
            hi = np.empty(cap, dtype=np.int64)
            best_g = np.full(nv, np.inf)
            touched = np.empty(rcap, dtype=np.int64)
            pred = np.full(nv, -1, dtype=np.int64)
        ln, last, _, stt, _ = _search(V, T, NB, NBJ, corner, px, py, t, gx, gy, tg, nf, ni, rf, ri, hf, hi,
                                      best_g, touched, gstar, pred)
        if stt != 0 or last <= 0:
            # -1 unreachable, -2 out of capacity (the caller searches again), -3 the goal in sight after all
            first[i] = -1 if stt == 1 else (-2 if stt == 2 else -3)
            continue
        r = last
        while ri[r, 1] > 0:
            r = ri[r, 1]
        first[i] = ri[r, 0]
        cache_v[t] = ri[r, 0]
        cache_p[t, 0], cache_p[t, 1] = px, py
    return first


@_njit
def _fleet_fields(V, T, NB, NBJ, corner, gx0, gy0, gcell, gnx, gny, gstart, gtri,  # type: ignore[no-untyped-def]
                  bisector, corner_tri, rows, slot, P, tp, G, tg, dist, gpred, cache_v, cache_p, tail_at, tail_n,
                  tail_rest, pool, pool_tb, pool_q, reuse, nf, ni, rf, ri, hf, hi, best_g, touched, pred, first, at,
                  cnt, ps, gs, goal, lookahead, anchor, next_xy, offset, direct, reachable):
    """`_route_field` for a whole fleet whose goals have fields (slot (N,) the field of each row, its arrays
    stacked: dist (F, nv) ...), and each first corner's checked tail looked up too: for each of `rows`, first
    (N,) as _route_field's, and where the tail kept for that corner (tail_at, tail_n into pool) starts with a
    leg the boat sees, at / cnt its place in pool and the row's route written (anchor, next_xy, offset as
    Water.route: ps the starts, gs the goals moved into the water, goal the goals asked); else at = -1 (the
    caller walks the field's chain). Unreachable goals (first -1) and goals in sight (-3) set direct /
    reachable. Returns how many rows need the chain walked. The search's work arrays (nf ... pred) are the
    caller's, best_g all inf (each search leaves it so)."""
    walks = 0
    for j in range(rows.shape[0]):
        i = rows[j]
        f = slot[i]
        t = tp[i]
        at[i] = -1
        if t < 0:
            first[i] = -1
            direct[i] = True
            reachable[i] = False
            continue
        px, py = P[i, 0], P[i, 1]
        v = cache_v[f, t]
        fv = -1
        if v >= 0:
            moved = np.hypot(px - cache_p[f, t, 0], py - cache_p[f, t, 1])
            vx, vy = V[v, 0], V[v, 1]
            total = np.hypot(vx - px, vy - py) + dist[f, v]
            if 2.0 * moved <= reuse * total:
                qx, qy = vx + 1e-6 * bisector[v, 0], vy + 1e-6 * bisector[v, 1]
                tq = corner_tri[v]  # (where that point lies, found once per corner: -2 not yet)
                if tq == -2:
                    tq = corner_tri[v] = _locate(V, T, gx0, gy0, gcell, gnx, gny, gstart, gtri, qx, qy)
                if tq >= 0 and _segment_free(V, T, NB, t, px, py, tq, qx, qy):
                    fv = v
        if fv < 0:
            ln, last, _, stt, _ = _search(V, T, NB, NBJ, corner, px, py, t, G[i, 0], G[i, 1], tg[i], nf, ni, rf, ri,
                                          hf, hi, best_g, touched, dist[f], pred)
            if stt != 0 or last <= 0:
                first[i] = -1 if stt == 1 else (-2 if stt == 2 else -3)
                if stt == 1:
                    direct[i] = True
                    reachable[i] = False
                elif stt != 2:
                    direct[i] = True
                continue
            r = last
            while ri[r, 1] > 0:
                r = ri[r, 1]
            fv = ri[r, 0]
            cache_v[f, t] = fv
            cache_p[f, t, 0], cache_p[f, t, 1] = px, py
        first[i] = fv
        walks += 1
        a = tail_at[f, fv]
        if a < 0:
            continue
        # the tail's first bend, located and nudged as _locate_many does (once per tail: pool_tb -2 not yet)
        tb = pool_tb[a]
        if tb == -2:
            bx, by = pool[a, 0], pool[a, 1]
            tb = pool_tb[a] = _locate(V, T, gx0, gy0, gcell, gnx, gny, gstart, gtri, bx, by)
            if tb >= 0:
                cx = (V[T[tb, 0], 0] + V[T[tb, 1], 0] + V[T[tb, 2], 0]) / 3.0
                cy = (V[T[tb, 0], 1] + V[T[tb, 1], 1] + V[T[tb, 2], 1]) / 3.0
                pool_q[a, 0] = bx + NUDGE * (cx - pool[a, 0])
                pool_q[a, 1] = by + NUDGE * (cy - pool[a, 1])
        if tb < 0:
            continue
        if _segment_free(V, T, NB, t, px, py, tb, pool_q[a, 0], pool_q[a, 1]):
            walks -= 1
            k = tail_n[f, fv]
            at[i] = a
            cnt[i] = k
            anchor[i, 0], anchor[i, 1] = pool[a, 0], pool[a, 1]
            next_xy[i, 0], next_xy[i, 1] = pool[a, 0], pool[a, 1]
            offset[i] = tail_rest[f, fv] + np.hypot(gs[i, 0] - goal[i, 0], gs[i, 1] - goal[i, 1])
            if np.hypot(ps[i, 0] - pool[a, 0], ps[i, 1] - pool[a, 1]) < lookahead:
                if k > 1:
                    next_xy[i, 0], next_xy[i, 1] = pool[a + 1, 0], pool[a + 1, 1]
                else:
                    next_xy[i, 0], next_xy[i, 1] = goal[i, 0], goal[i, 1]
    return walks


@_njit
def _assemble_paths(P, G, at, cnt, src, at2, cnt2, src2):  # type: ignore[no-untyped-def]
    """Every row's path P[i] -> bends -> G[i] in one flat array with offsets (N + 1,): row i's bends are
    src[at[i]:at[i] + cnt[i]] where at[i] >= 0, else src2[at2[i]:at2[i] + cnt2[i]] where at2[i] >= 0, else none."""
    n = P.shape[0]
    off = np.zeros(n + 1, dtype=np.int64)
    for i in range(n):
        off[i + 1] = off[i] + 2 + (cnt[i] if at[i] >= 0 else (cnt2[i] if at2[i] >= 0 else 0))
    out = np.empty((off[n], 2))
    for i in range(n):
        o = off[i]
        out[o, 0], out[o, 1] = P[i, 0], P[i, 1]
        if at[i] >= 0:
            for k in range(cnt[i]):
                out[o + 1 + k, 0], out[o + 1 + k, 1] = src[at[i] + k, 0], src[at[i] + k, 1]
        elif at2[i] >= 0:
            for k in range(cnt2[i]):
                out[o + 1 + k, 0], out[o + 1 + k, 1] = src2[at2[i] + k, 0], src2[at2[i] + k, 1]
        e = off[i + 1] - 1
        out[e, 0], out[e, 1] = G[i, 0], G[i, 1]
    return out, off


@_njit
def field_chains(gpred, first):  # type: ignore[no-untyped-def]
    """The corners from each first corner to the goal along a field's chain, flattened, with offsets."""
    n = first.shape[0]
    nv = gpred.shape[0]
    off = np.zeros(n + 1, dtype=np.int64)
    for i in range(n):
        c, v = 0, first[i]
        while v >= 0 and c <= nv:
            c += 1
            v = gpred[v]
        off[i + 1] = off[i] + c
    out = np.empty(off[n], dtype=np.int64)
    for i in range(n):
        j, v = off[i], first[i]
        while v >= 0 and j < off[i + 1]:
            out[j] = v
            j += 1
            v = gpred[v]
    return out, off


# ----------------------------------------------------------------------------------------- the mesh


def _polys(geom: Polygon | MultiPolygon) -> list[Polygon]:
    if geom.is_empty:
        return []
    if isinstance(geom, Polygon):
        return [geom]
    return [g for g in getattr(geom, "geoms", []) if isinstance(g, Polygon) and not g.is_empty]


class FieldStore:
    """The distance fields of up to `capacity` goals in stacked arrays, one slot per goal, so that a fleet's
    query is one kernel call whatever its goals: dist / pred (F, nv) as `NavMesh.field`; the per-triangle
    cache of first corners cache_v (F, nt), cache_p (F, nt, 2) (see _route_field); and each first corner's
    checked tail (its pushed bends and the length from there to the goal): tail_at / tail_n / tail_rest
    (F, nv), the bends in `pool` (shared by all slots, compacted when full), tail_count (F,) tails per slot."""

    POOL_POINTS = 1024  # the pool's first size, in bends

    def __init__(self, nv: int, nt: int, capacity: int) -> None:
        self.nv, self.nt, self.capacity = nv, nt, capacity
        self.pool = np.empty((self.POOL_POINTS, 2))
        # each bend's triangle and nudged point, found at the tail's first check (-2: not yet; see _fleet_fields)
        self.pool_tb = np.full(self.POOL_POINTS, -2, dtype=np.int64)
        self.pool_q = np.empty((self.POOL_POINTS, 2))
        self.used = 0
        self._alloc(0)

    def _alloc(self, f: int) -> None:
        nv, nt = self.nv, self.nt
        self.dist = np.full((f, nv), np.inf)
        self.pred = np.full((f, nv), -1, dtype=np.int64)
        self.cache_v = np.full((f, nt), -1, dtype=np.int64)
        self.cache_p = np.zeros((f, nt, 2))
        self.tail_at = np.full((f, nv), -1, dtype=np.int64)
        self.tail_n = np.zeros((f, nv), dtype=np.int64)
        self.tail_rest = np.zeros((f, nv))
        self.tail_count = np.zeros(f, dtype=np.int64)

    @property
    def slots(self) -> int:
        return len(self.tail_count)

    def grow(self) -> None:
        """Room for more slots (doubling, up to `capacity`); the fields kept stay in theirs."""
        old = (self.dist, self.pred, self.cache_v, self.cache_p, self.tail_at, self.tail_n, self.tail_rest,
               self.tail_count)
        f = len(old[-1])
        self._alloc(min(self.capacity, max(4, 2 * f)))
        for new, was in zip((self.dist, self.pred, self.cache_v, self.cache_p, self.tail_at, self.tail_n,
                             self.tail_rest, self.tail_count), old, strict=True):
            new[:f] = was

    def reset(self, f: int, dist: FloatArray, pred: IntArray) -> None:
        """Slot f holds a new goal's field: no cached corner, no tail."""
        self.dist[f], self.pred[f] = dist, pred
        self.cache_v[f] = -1
        self.clear_tails(f)

    def clear_tails(self, f: int) -> None:
        self.tail_at[f] = -1
        self.tail_count[f] = 0

    def put_tail(self, f: int, v: int, pts: FloatArray, rest: float, limit: int) -> None:
        """Keep the tail `pts` (k, 2), `rest` m to the goal, of first corner v in slot f; a slot holding `limit`
        tails drops them all first."""
        if self.tail_count[f] >= limit:
            self.clear_tails(f)
        if self.tail_at[f, v] < 0:
            self.tail_count[f] += 1
        k = len(pts)
        if self.used + k > len(self.pool):
            self._compact(k)
        self.pool[self.used:self.used + k] = pts
        self.pool_tb[self.used:self.used + k] = -2
        self.tail_at[f, v], self.tail_n[f, v], self.tail_rest[f, v] = self.used, k, rest
        self.used += k

    def _compact(self, need: int) -> None:
        # the live tails moved to the front, in slot / corner order; the pool doubled if still short of room
        fs, vs = np.nonzero(self.tail_at >= 0)
        starts, lens = self.tail_at[fs, vs], self.tail_n[fs, vs]
        live = int(lens.sum())
        size = len(self.pool)
        while live + need > size // 2:
            size *= 2
        new_at = np.cumsum(lens) - lens
        src = np.repeat(starts - new_at, lens) + np.arange(live)
        pool, pool_tb, pool_q = np.empty((size, 2)), np.full(size, -2, dtype=np.int64), np.empty((size, 2))
        pool[:live], pool_tb[:live], pool_q[:live] = self.pool[src], self.pool_tb[src], self.pool_q[src]
        self.pool, self.pool_tb, self.pool_q, self.used = pool, pool_tb, pool_q, live
        self.tail_at[fs, vs] = new_at


class NavMesh:
    """The constrained Delaunay triangulation of a (multi)polygon with its adjacency and a point-location grid.

    `V` (nv, 2) vertices, `T` (nt, 3) CCW triangles, `NB` (nt, 3) the triangle across edge k (T[k] -> T[k+1])
    or -1 on the boundary, `NBJ` the index of that edge in the neighbour, `reflex` (nv,) vertices where the
    water turns more than 180 degrees (the only places a shortest path bends), `bisector` (nv, 2) unit vectors
    from each reflex vertex away from land.
    """

    def __init__(self, water: Polygon | MultiPolygon) -> None:
        polys = [orient(p, sign=1.0) for p in _polys(water)]
        self.V = np.zeros((0, 2))
        self.T = np.zeros((0, 3), dtype=np.int64)
        self.NB = np.zeros((0, 3), dtype=np.int64)
        self.NBJ = np.zeros((0, 3), dtype=np.int64)
        self.reflex = np.zeros(0, dtype=bool)
        self.bisector = np.zeros((0, 2))
        # the fleet search's work arrays, kept between queries (about 20 MB at 5 000 coast vertices)
        self._work: list[tuple[npt.NDArray[Any], ...]] = []
        if not polys:
            self._grid(np.zeros((0, 3, 2)))
            return
        # Vertices: the rings' coordinates; reflex flags and bisectors from each ring (water on the left).
        ring_xy, reflex, bis = [], [], []
        for poly in polys:
            for ring in (poly.exterior, *poly.interiors):
                c = np.asarray(ring.coords)[:-1, :2]
                if len(c) < 3:
                    continue
                a, b = c - np.roll(c, 1, axis=0), np.roll(c, -1, axis=0) - c
                cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
                ring_xy.append(c)
                reflex.append(cross < -1e-12)  # a right turn with water on the left
                na = np.column_stack([-a[:, 1], a[:, 0]]) / np.maximum(np.hypot(*a.T), 1e-300)[:, None]
                nb = np.column_stack([-b[:, 1], b[:, 0]]) / np.maximum(np.hypot(*b.T), 1e-300)[:, None]
                s = na + nb  # both normals point into the water
                bis.append(s / np.maximum(np.hypot(*s.T), 1e-300)[:, None])
        xy = np.concatenate(ring_xy)
        uniq, first, inv = np.unique(xy, axis=0, return_index=True, return_inverse=True)
        self.V = uniq
        self.reflex = np.zeros(len(uniq), dtype=bool)
        self.reflex[inv.ravel()] = np.concatenate(reflex)
        self.bisector = np.concatenate(bis)[first]
        tris = shapely.get_parts(shapely.constrained_delaunay_triangles(shapely.MultiPolygon(polys)
                                                                        if len(polys) > 1 else polys[0]))
        tc = shapely.get_coordinates(tris).reshape(-1, 4, 2)[:, :3]
        # Map triangle corners to vertex indices (GEOS keeps the input coordinates exactly).
        flat = tc.reshape(-1, 2)
        # uniq is sorted by x then y: search x, then resolve the few vertices that share an x exactly
        lo = np.searchsorted(uniq[:, 0], flat[:, 0], side="left")
        hi = np.searchsorted(uniq[:, 0], flat[:, 0], side="right")
        for j in np.flatnonzero(hi - lo != 1):
            cand = np.arange(lo[j], hi[j])
            hit = cand[uniq[cand, 1] == flat[j, 1]]
            lo[j] = hit[0] if len(hit) else -1
        T = lo.astype(np.int64).reshape(-1, 3)
        if (T < 0).any() or not np.allclose(self.V[T], tc):
            raise RuntimeError("triangulation vertices do not match the water's vertices")
        # CCW
        p0, p1, p2 = self.V[T[:, 0]], self.V[T[:, 1]], self.V[T[:, 2]]
        area = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0])
        keep = area != 0.0
        T = T[keep]
        cw = area[keep] < 0
        T[cw] = T[cw][:, [0, 2, 1]]
        self.T = T
        # Adjacency: match each directed edge (a, b) with its twin (b, a).
        nt = len(T)
        a = T.ravel()
        b = T[:, [1, 2, 0]].ravel()
        nv = len(self.V)
        key = a * nv + b
        twin = b * nv + a
        order = np.argsort(key)
        pos = np.searchsorted(key[order], twin)
        pos = np.minimum(pos, len(key) - 1)
        found = key[order][pos] == twin
        other = np.where(found, order[pos], -1)
        self.NB = np.where(other >= 0, other // 3, -1).reshape(nt, 3).astype(np.int64)
        self.NBJ = np.where(other >= 0, other % 3, -1).reshape(nt, 3).astype(np.int64)
        self._grid(self.V[T])

    def _grid(self, tri_xy: FloatArray) -> None:
        # where each corner's point 1e-6 m out along its bisector lies (-2: not looked up yet; see _fleet_fields)
        self.corner_tri = np.full(len(self.V), -2, dtype=np.int64)
        nt = len(tri_xy)
        if nt == 0:
            self.g0 = (0.0, 0.0)
            self.gcell, self.gnx, self.gny = 1.0, 1, 1
            self.gstart, self.gtri = np.zeros(2, dtype=np.int64), np.zeros(0, dtype=np.int64)
            return
        lo, hi = tri_xy.min(axis=(0, 1)), tri_xy.max(axis=(0, 1))
        span = np.maximum(hi - lo, 1e-9)
        cell = float(np.sqrt(span[0] * span[1] / max(nt, 1))) * 1.5
        lo = lo - 1e-6 * span.max() - 1e-9
        nx, ny = int(span[0] / cell) + 2, int(span[1] / cell) + 2
        tlo, thi = tri_xy.min(axis=1), tri_xy.max(axis=1)
        i0 = np.floor((tlo - lo) / cell).astype(np.int64)
        i1 = np.floor((thi - lo) / cell).astype(np.int64)
        i0 = np.clip(i0 - 0, 0, [nx - 1, ny - 1])
        i1 = np.clip(i1, 0, [nx - 1, ny - 1])
        cx = i1[:, 0] - i0[:, 0] + 1
        cy = i1[:, 1] - i0[:, 1] + 1
        cnt = cx * cy
        tid = np.repeat(np.arange(nt), cnt)
        start = np.repeat(np.cumsum(cnt) - cnt, cnt)
        local = np.arange(int(cnt.sum())) - start
        gx = i0[tid, 0] + local % cx[tid]
        gy = i0[tid, 1] + local // cx[tid]
        cellid = gy * nx + gx
        order = np.argsort(cellid, kind="stable")
        self.gtri = tid[order].astype(np.int64)
        counts = np.bincount(cellid, minlength=nx * ny)
        self.gstart = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.g0 = (float(lo[0]), float(lo[1]))
        self.gcell, self.gnx, self.gny = cell, nx, ny

    # ------------------------------------------------------------------------------------- queries

    def locate(self, p: FloatArray) -> tuple[IntArray, FloatArray]:
        """(N,) triangle of each point (-1 outside) and the points nudged into their triangles."""
        p = np.ascontiguousarray(p, dtype=float).reshape(-1, 2)
        return _locate_many(self.V, self.T, self.g0[0], self.g0[1], self.gcell, self.gnx, self.gny,
                            self.gstart, self.gtri, p)

    def locate_pairs(self, p: FloatArray, g: FloatArray
                     ) -> tuple[IntArray, FloatArray, IntArray, FloatArray, npt.NDArray[np.bool_]]:
        """`locate` of p and of g (N, 2), and `segments_free` between the located points, in one call."""
        return _locate_pairs(self.V, self.T, self.NB, self.g0[0], self.g0[1], self.gcell, self.gnx, self.gny,
                             self.gstart, self.gtri, np.ascontiguousarray(p, dtype=float).reshape(-1, 2),
                             np.ascontiguousarray(g, dtype=float).reshape(-1, 2))

    def segments_free(self, tp: IntArray, p: FloatArray, tg: IntArray, g: FloatArray) -> npt.NDArray[np.bool_]:
        """(N,) whether each segment p -> g (located and nudged points) stays in the mesh."""
        return _segments_free(self.V, self.T, self.NB, tp, p, tg, g)

    def field(self, tg: int, g: FloatArray) -> tuple[FloatArray, IntArray]:
        """Geodesic distance from the located goal g (2,) to every vertex (inf where unreachable) and each
        vertex's next corner towards g (-1: g in sight): what `shortest(..., field=...)` finishes a route with."""
        cap = max(4096, 16 * len(self.T))
        rcap = max(1024, 4 * len(self.V))
        for _ in range(6):
            dist, pred, status = _field(self.V, self.T, self.NB, self.NBJ, self.reflex, float(g[0]), float(g[1]),
                                        int(tg), cap, rcap)
            if status != 2:
                break
            cap, rcap = cap * 4, rcap * 4
        return dist, pred

    def first_corners(self, tp: IntArray, p: FloatArray, tg: int, g: FloatArray, field: tuple[FloatArray, IntArray],
                      cache: tuple[IntArray, FloatArray], reuse: float) -> IntArray:
        """(N,) the first corner of each start's shortest route to the field's goal (-1 unreachable, -2 out of
        search capacity, -3 the goal in sight); see _route_field for the cache (per triangle, updated in place)."""
        gstar, gpred = field
        cap = max(4096, 8 * len(self.T))
        rcap = max(1024, 2 * len(self.V))
        return _route_field(self.V, self.T, self.NB, self.NBJ, self.reflex, self.g0[0], self.g0[1], self.gcell,
                            self.gnx, self.gny, self.gstart, self.gtri, self.bisector, np.ascontiguousarray(p),
                            tp, float(g[0]), float(g[1]), int(tg), gstar, gpred, cache[0], cache[1], reuse, cap,
                            rcap)

    def fleet_first_corners(self, rows: IntArray, slot: IntArray, tp: IntArray, p: FloatArray, tg: IntArray,
                            g: FloatArray, fields: FieldStore, reuse: float, first: IntArray, at: IntArray,
                            cnt: IntArray, route: tuple[npt.NDArray[Any], ...], lookahead: float) -> int:
        """`first_corners` for the rows `rows` of a fleet at once, row i searching field slot[i] of `fields`,
        and the routes of those whose kept tail is seen written: see _fleet_fields (first, at, cnt, and
        route = (ps, gs, goal, anchor, next_xy, offset, direct, reachable), updated in place). Returns how many
        rows still need their field's chain walked."""
        if not len(rows):
            return 0
        try:  # one search at a time uses a set (list.pop is atomic: a concurrent query allocates its own)
            work = self._work.pop()
        except IndexError:
            cap = max(4096, 8 * len(self.T))
            rcap = max(1024, 2 * len(self.V))
            nv = len(self.V)
            work = (np.empty((cap, 4)), np.empty((cap, 5), dtype=np.int64), np.empty((rcap, 3)),
                    np.empty((rcap, 2), dtype=np.int64), np.empty(cap), np.empty(cap, dtype=np.int64),
                    np.full(nv, np.inf), np.empty(rcap, dtype=np.int64), np.full(nv, -1, dtype=np.int64))
        ps, gs, goal, anchor, next_xy, offset, direct, reachable = route
        walks = _fleet_fields(self.V, self.T, self.NB, self.NBJ, self.reflex, self.g0[0], self.g0[1], self.gcell,
                              self.gnx, self.gny, self.gstart, self.gtri, self.bisector, self.corner_tri, rows, slot,
                              p, tp, g, tg, fields.dist, fields.pred, fields.cache_v, fields.cache_p, fields.tail_at,
                              fields.tail_n, fields.tail_rest, fields.pool, fields.pool_tb, fields.pool_q, reuse,
                              *work, first, at, cnt,
                              ps, gs, goal, lookahead, anchor, next_xy, offset, direct, reachable)
        if not self._work:
            self._work.append(work)
        return int(walks)

    def shortest(self, tp: IntArray, p: FloatArray, tg: IntArray, g: FloatArray,
                 field: tuple[FloatArray, IntArray] | None = None) -> tuple[FloatArray, list[IntArray]]:
        """Exact shortest paths in the mesh: lengths (N,) (inf: unreachable) and the vertex indices each
        path bends at (start and goal excluded). With `field` (of the one goal all rows share), each search
        covers only what the start sees and ends at the first corner it reaches."""
        n = len(p)
        if n == 0:
            return np.zeros(0), []
        cap = max(4096, 8 * len(self.T))
        rcap = max(1024, 2 * len(self.V))
        gstar, gpred = field if field is not None else (np.empty(0), np.empty(0, dtype=np.int64))
        for _ in range(4):
            length, status, verts, off = _route_many(self.V, self.T, self.NB, self.NBJ, self.reflex,
                                                     np.ascontiguousarray(p), tp, np.ascontiguousarray(g), tg,
                                                     cap, rcap, gstar, gpred)
            if not (status == 2).any():
                break
            cap, rcap = cap * 4, rcap * 4
        return length, [verts[off[i]:off[i + 1]] for i in range(n)]


def assemble_paths(p: FloatArray, g: FloatArray, at: IntArray, cnt: IntArray, src: FloatArray, at2: IntArray,
                   cnt2: IntArray, src2: FloatArray) -> tuple[FloatArray, IntArray]:
    """Each row's path p -> bends -> g, flat, with offsets (N + 1,) (see _assemble_paths)."""
    return _assemble_paths(np.ascontiguousarray(p, dtype=float), np.ascontiguousarray(g, dtype=float), at, cnt,
                           src, at2, cnt2, src2)


def warm_up() -> None:
    """Compile every kernel into numba's on-disk cache on a small water with an island (make install)."""
    water = Polygon([(0, 0), (60, 0), (60, 40), (0, 40)], [[(25, 10), (35, 10), (35, 30), (25, 30)]])
    mesh = NavMesh(water.buffer(-2.0, quad_segs=4))
    p, g = np.array([[10.0, 20.0], [12.0, 5.0]]), np.array([[50.0, 20.0], [50.0, 20.0]])
    tp, pn = mesh.locate(p)
    tg, gn = mesh.locate(g)
    mesh.segments_free(tp, pn, tg, gn)
    mesh.shortest(tp, pn, tg, gn)
    field = mesh.field(int(tg[0]), gn[0])
    field_chains(field[1], np.zeros(1, dtype=np.int64))
    # the fleet query's kernels (Water.route), with the argument types it passes; not `first_corners`
    # (_route_field), which only the goal-by-goal reference calls (tests, benchmarks): compiled at its first use
    tp, pn, tg, gn, direct = mesh.locate_pairs(p, g)
    store = FieldStore(len(mesh.V), len(mesh.T), 4)
    store.grow()
    store.reset(0, *field)
    store.put_tail(0, int(np.flatnonzero(mesh.reflex)[0]), np.array([[30.0, 35.0]]), 1.0, 8)
    n = len(p)
    first, at, cnt = (np.full(n, -1, dtype=np.int64), np.full(n, -1, dtype=np.int64), np.zeros(n, dtype=np.int64))
    route = (p, g, g.copy(), g.copy(), g.copy(), np.zeros(n), direct, np.ones(n, dtype=bool))
    mesh.fleet_first_corners(np.arange(n), np.zeros(n, dtype=np.int64), tp, pn, tg, gn, store, 1e-3, first, at, cnt,
                             route, 1.5)
    assemble_paths(p, g, at, cnt, store.pool, at, cnt, np.zeros((0, 2)))


def _kernels() -> list[object]:
    return [v for v in globals().values() if hasattr(v, "_cache") and hasattr(v, "py_func") and v is not _route_field]


GROUP = _jit.group("navigation", warm_up, "the path search on the water's mesh (point location, walks, Polyanya)",
                   kernels=_kernels)


if __name__ == "__main__":
    warm_up()
