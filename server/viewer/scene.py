"""The tab's 3D scene (viser nodes): boats, battery bars, Voronoi cells and centroids, docks, trails, labels,
the density image and the water, updated from `SceneFrame`s by the update thread."""

from __future__ import annotations

import contextlib
import math
from typing import Any

import numpy as np
import numpy.typing as npt
from shapely import contains_xy
from shapely.geometry import Polygon

from server.viewer.geometry import (
    BOAT_LENGTH_PER_EXTENT,
    GREEN,
    HEATMAP_PX,
    WATER_LOW,
    SceneFrame,
    box_mesh,
    circle_segments,
    density_grid,
    diamond_mesh,
    heat_image,
    hull_mesh,
    vehicle_color,
)
from server.viewer.state import (
    LABEL_HZ,
    LABELS_DEFAULT_MAX_N,
    TRAIL_HZ,
    _ClientView,
    _Handles,
    _RunFeed,
    _short,
    _ViewerBase,
)


class _Scene(_ViewerBase):
    """The scene part of `FleetViewer`."""

    def _clear_scene(self, view: _ClientView) -> None:
        with view.lock:
            h, view.handles = view.handles, None
            if h is None:
                return
            nodes = [
                h.boats,
                h.bars,
                h.bar_frames,
                h.centroids,
                h.edges,
                h.trails,
                h.links,
                h.rings,
                h.chargers,
            ]
            nodes += [h.outline, h.heat, *h.labels, *h.controls.values(), *h.water, h.paths]
            for node in nodes:
                if node is not None:
                    with contextlib.suppress(Exception):
                        node.remove()

    def _build_scene(self, view: _ClientView, feed: _RunFeed, sf: SceneFrame) -> _Handles:
        """Create a tab's nodes for a run with N vehicles."""
        scene = view.client.scene
        n = len(sf.ids)
        region = feed.region if feed.region is not None else _bbox_region(sf)
        extent = float(np.ptp(region, axis=0).max()) if len(region) else 100.0
        view.scale = L = max(extent / BOAT_LENGTH_PER_EXTENT, 0.5)
        colors = np.array([vehicle_color(i) for i in range(n)], dtype=np.uint8).reshape(n, 3)
        zeros = np.zeros((n, 3), dtype=np.float32)
        ident = np.tile(np.array([1, 0, 0, 0], dtype=np.float32), (n, 1))
        hv, hf = hull_mesh()
        bv, bf = box_mesh(-0.5, 0.5, -0.5, 0.5, 0.0, 1.0)
        fv, ff = box_mesh(-0.6, 0.6, -0.6, 0.6, 0.0, 1.0)
        dv, df = diamond_mesh()
        boats = scene.add_batched_meshes_simple(
            "/fleet/boats",
            hv * L,
            hf,
            ident,
            zeros,
            batched_colors=colors,
            flat_shading=True,
            side="double",
            lod="off",
            cast_shadow=False,
            receive_shadow=False,
        )
        bar_w = 0.16 * L
        bars = scene.add_batched_meshes_simple(
            "/fleet/battery",
            bv,
            bf,
            ident,
            zeros,
            batched_scales=np.ones((n, 3), dtype=np.float32),
            batched_colors=np.tile(np.array(GREEN, dtype=np.uint8), (n, 1)),
            lod="off",
            cast_shadow=False,
            receive_shadow=False,
        )
        frames_scale = np.tile(np.array([bar_w, bar_w, self._bar_height(L)], dtype=np.float32), (n, 1))
        bar_frames = scene.add_batched_meshes_simple(
            "/fleet/battery_case",
            fv,
            ff,
            ident,
            zeros,
            batched_scales=frames_scale,
            batched_colors=(60, 72, 90),
            opacity=0.35,
            lod="off",
            cast_shadow=False,
            receive_shadow=False,
        )
        centroids = scene.add_batched_meshes_simple(
            "/coverage/centroids",
            dv * (0.45 * L),
            df,
            ident,
            zeros,
            batched_colors=colors,
            flat_shading=True,
            lod="off",
            cast_shadow=False,
            receive_shadow=False,
        )
        edges = scene.add_line_segments(
            "/coverage/cells", sf.edges, colors=(190, 230, 255), thickness=1.6, thickness_units="screen"
        )
        empty = np.zeros((1, 2, 3), dtype=np.float32)
        trails = scene.add_line_segments(
            "/fleet/trails", empty, colors=(0, 0, 0), thickness=2.0, thickness_units="screen"
        )
        links = scene.add_line_segments(
            "/coverage/targets", empty, colors=(120, 140, 160), thickness=1.0, thickness_units="screen"
        )
        rings = scene.add_line_segments(
            "/stations/radius", empty, colors=(255, 213, 79), thickness=2.5, thickness_units="screen"
        )
        pv, pf = box_mesh(-0.12, 0.12, -0.12, 0.12, 0.0, 0.45)
        chargers = scene.add_batched_meshes_simple(
            "/stations/chargers",
            pv * np.array([L, L, L], dtype=np.float32),
            pf,
            np.tile(np.array([1, 0, 0, 0], dtype=np.float32), (max(len(sf.station_ids), 1), 1)),
            np.zeros((max(len(sf.station_ids), 1), 3), dtype=np.float32),
            batched_colors=(255, 213, 79),
            lod="off",
            cast_shadow=False,
            receive_shadow=False,
        )
        closed = np.vstack([region, region[:1]])
        outline_seg = np.stack([closed[:-1], closed[1:]], axis=1)
        outline_seg = np.concatenate([outline_seg, np.full(outline_seg.shape[:2] + (1,), 0.1)], axis=-1)
        outline = scene.add_line_segments(
            "/area/outline",
            outline_seg.astype(np.float32),
            colors=(236, 240, 241),
            thickness=3.0,
            thickness_units="screen",
        )
        h = _Handles(n, boats, bars, bar_frames, centroids, edges, trails, links, rings, chargers, outline)
        self._draw_water(scene, feed, h)
        if view.labels_on is None:
            view.labels_on = n <= LABELS_DEFAULT_MAX_N
            view.gui["labels"].value = view.labels_on
        return h

    @staticmethod
    def _bar_height(L: float) -> float:
        return 1.2 * L

    def _update_heat(self, view: _ClientView, h: _Handles, feed: _RunFeed, sf: SceneFrame) -> None:
        if h.heat is not None and h.heat_key == sf.density_key:
            return
        region = feed.region if feed.region is not None else _bbox_region(sf)
        xmin, ymin = region.min(axis=0)
        xmax, ymax = region.max(axis=0)
        pad = 0.04 * max(xmax - xmin, ymax - ymin)
        bounds = (xmin - pad, ymin - pad, xmax + pad, ymax + pad)
        if feed.heat is None or feed.heat[0] != sf.density_key:
            w, hgt = bounds[2] - bounds[0], bounds[3] - bounds[1]
            nx = HEATMAP_PX if w >= hgt else max(8, round(HEATMAP_PX * w / hgt))
            ny = HEATMAP_PX if hgt >= w else max(8, round(HEATMAP_PX * hgt / w))
            phi = density_grid(sf.density, bounds, nx, ny)
            gx, gy = np.meshgrid(np.linspace(bounds[0], bounds[2], nx), np.linspace(bounds[1], bounds[3], ny))
            inside = contains_xy(self._water_polygon(feed, region), gx, gy)
            feed.heat = (sf.density_key, heat_image(phi, inside))
        img = feed.heat[1]
        center = ((bounds[0] + bounds[2]) / 2, (bounds[1] + bounds[3]) / 2, -0.02)
        if h.heat is None:
            h.heat = view.client.scene.add_image(
                "/area/density",
                img,
                bounds[2] - bounds[0],
                bounds[3] - bounds[1],
                format="png",
                position=center,
                cast_shadow=False,
                receive_shadow=False,
            )
        else:
            h.heat.image = img
        h.heat_key = sf.density_key
        comps = list(sf.density.components)
        view.components = comps
        options = [
            f"#{k} ({c.mean[0]:.0f}, {c.mean[1]:.0f}) w={c.weight:g} s={c.sigma[0]:g}" for k, c in enumerate(comps)
        ] or ["(none)"]
        dd = view.gui["hotspot"]
        if tuple(dd.options) != tuple(options):
            dd.options = options
            dd.value = options[-1]

    def _update_stations(self, view: _ClientView, h: _Handles, sf: SceneFrame) -> None:
        key = (tuple(sf.station_ids), sf.station_xy.tobytes(), sf.station_r.tobytes())
        if key == h.station_key:
            return
        h.station_key = key
        k = len(sf.station_ids)
        if k:
            h.rings.points = circle_segments(sf.station_xy, sf.station_r)
            h.rings.colors = np.array([255, 213, 79], dtype=np.uint8)
            h.chargers.batched_positions = np.concatenate([sf.station_xy, np.zeros((k, 1))], axis=1).astype(np.float32)
            h.chargers.batched_wxyzs = np.tile(np.array([1, 0, 0, 0], dtype=np.float32), (k, 1))
        for sid, (x, y) in zip(sf.station_ids, sf.station_xy, strict=True):
            ctl = h.controls.get(sid)
            if ctl is None:
                ctl = view.client.scene.add_transform_controls(
                    f"/stations/drag/{sid}",
                    scale=1.1 * view.scale,
                    active_axes=(True, True, False),
                    disable_rotations=True,
                    disable_sliders=False,
                    depth_test=False,
                    position=(float(x), float(y), 0.3),
                    visible=view.drag_stations,
                )
                h.controls[sid] = ctl
                ctl.on_update(self._station_drag_callback(view, sid))
            elif sid not in view.dragging:
                ctl.position = (float(x), float(y), 0.3)

    def _push(self, view: _ClientView, feed: _RunFeed, sf: SceneFrame, now: float) -> None:
        """Update one tab's scene to frame `sf` (called by the update thread)."""
        with view.lock:
            if view.run_id != feed.run_id:
                return
            h = view.handles
            if h is None or h.n != len(sf.ids):
                self._clear_scene(view)
                h = view.handles = self._build_scene(view, feed, sf)
            L = view.scale
            n = h.n
            client = view.client
            with client.atomic():
                xyz = np.zeros((n, 3), dtype=np.float32)
                xyz[:, :2] = sf.xy
                h.boats.batched_positions = xyz
                h.boats.batched_wxyzs = sf.wxyz
                bar_pos = xyz.copy()
                bar_pos[:, 2] = 0.55 * L
                top = self._bar_height(L)
                h.bar_frames.batched_positions = bar_pos
                scales = np.empty((n, 3), dtype=np.float32)
                scales[:, 0] = scales[:, 1] = 0.16 * L
                scales[:, 2] = np.maximum(sf.energy_frac, 0.02) * top
                h.bars.batched_positions = bar_pos
                h.bars.batched_scales = scales
                h.bars.batched_colors = sf.bar_colors
                cz = np.zeros((n, 3), dtype=np.float32)
                cz[:, :2] = sf.centroids
                cz[:, 2] = 0.3 * L
                h.centroids.batched_positions = cz
                h.edges.points = sf.edges  # viser skips unchanged arrays
                links = np.zeros((n, 2, 3), dtype=np.float32)
                links[:, 0, :2] = sf.xy
                links[:, 1, :2] = sf.centroids
                links[:, :, 2] = 0.06
                h.links.points = links
                self._update_heat(view, h, feed, sf)
                self._update_paths(h, feed)
                self._update_stations(view, h, sf)
                if now - view.last_trail >= 1.0 / TRAIL_HZ:
                    view.last_trail = now
                    self._update_trails(view, h, feed, sf)
                if now - view.last_label >= 1.0 / LABEL_HZ:
                    view.last_label = now
                    self._update_labels(view, h, sf, bar_pos, top)
            if view.camera_set_for != feed.run_id:
                view.camera_set_for = feed.run_id
                region = feed.region if feed.region is not None else _bbox_region(sf)
                c = region.mean(axis=0)
                ext = float(np.ptp(region, axis=0).max())
                with contextlib.suppress(Exception):
                    client.camera.up_direction = (0.0, 0.0, 1.0)
                    client.camera.position = (float(c[0]), float(c[1] - 0.52 * ext), 0.8 * ext)
                    client.camera.look_at = (float(c[0]), float(c[1] + 0.04 * ext), 0.0)
            self._update_status(view, sf)
            view.pushed_seq = sf.seq

    # ----------------------------------------------------------------------------- real waters

    @staticmethod
    def _water_polygon(feed: _RunFeed, region: npt.NDArray[np.float64]) -> Polygon:
        """The run's water with its islands as holes (the outline alone when the scenario has none)."""
        reg = (feed.scenario or {}).get("region")
        holes = reg.get("holes", []) if isinstance(reg, dict) else []
        with contextlib.suppress(Exception):
            return Polygon(region, [np.asarray(hh, dtype=float) for hh in holes])
        return Polygon(region)

    def _draw_water(self, scene: Any, feed: _RunFeed, h: _Handles) -> None:
        """Islands (land-coloured outlines, thick), the clearance line boats keep inside, the paths node."""
        region = feed.region
        if region is None:
            return
        poly = self._water_polygon(feed, region)
        clearance = float((feed.scenario or {}).get("clearance_m", 2.0) or 0.0)
        segs: list[npt.NDArray[np.float64]] = []
        for ring in poly.interiors:
            c = np.asarray(ring.coords)[:, :2]
            segs.append(np.stack([c[:-1], c[1:]], axis=1))
        if segs:
            pts = np.concatenate(segs)
            pts = np.concatenate([pts, np.full(pts.shape[:2] + (1,), 0.1)], axis=-1).astype(np.float32)
            h.water.append(scene.add_line_segments("/area/islands", pts, colors=(140, 115, 75),
                                                   thickness=4.0, thickness_units="screen"))
        if clearance > 0:
            with contextlib.suppress(Exception):
                from rsv_engine.world.water import Water

                rings = Water(poly, clearance_m=clearance).clearance_rings()
                cs = [np.stack([r[:-1], r[1:]], axis=1) for r in rings if len(r) > 2]
                if cs:
                    pts = np.concatenate(cs)
                    pts = np.concatenate([pts, np.full(pts.shape[:2] + (1,), 0.08)], axis=-1).astype(np.float32)
                    h.water.append(scene.add_line_segments("/area/clearance", pts, colors=(255, 140, 26),
                                                           thickness=1.2, thickness_units="screen"))
        h.paths = scene.add_line_segments("/fleet/paths", np.zeros((1, 2, 3), dtype=np.float32),
                                          colors=(242, 242, 77), thickness=2.0, thickness_units="screen")
        h.paths.visible = False

    @staticmethod
    def _update_paths(h: _Handles, feed: _RunFeed) -> None:
        """Each boat's planned path (from the frame) when it bends round land."""
        if h.paths is None:
            return
        segs = []
        for v in (feed.frame or {}).get("vehicles", []):
            path = v.get("path")
            if path and len(path) > 2:
                a = np.asarray(path, dtype=float)
                segs.append(np.stack([a[:-1], a[1:]], axis=1))
        if not segs:
            h.paths.visible = False
            return
        pts = np.concatenate(segs)
        h.paths.points = np.concatenate([pts, np.full(pts.shape[:2] + (1,), 0.12)], axis=-1).astype(np.float32)
        h.paths.visible = True

    def _update_trails(self, view: _ClientView, h: _Handles, feed: _RunFeed, sf: SceneFrame) -> None:
        k = min(len(feed.trail), int(view.trail_s * TRAIL_HZ))
        if k < 2 or view.trail_s <= 0:
            h.trails.visible = False
            return
        hist = np.stack(list(feed.trail)[-k:], axis=1)  # (N, k, 2)
        if hist.shape[0] != h.n:
            return
        seg = np.stack([hist[:, :-1], hist[:, 1:]], axis=2)  # (N, k-1, 2, 2)
        pts = np.concatenate([seg, np.full(seg.shape[:3] + (1,), 0.04)], axis=-1).reshape(-1, 2, 3)
        base = np.array([vehicle_color(i) for i in range(h.n)], dtype=float)  # (N, 3)
        age = np.linspace(0.0, 1.0, k)  # 0 oldest .. 1 newest
        fade = np.stack([age[:-1], age[1:]], axis=-1)[None, :, :, None]  # (1, k-1, 2, 1)
        cols = WATER_LOW + (base[:, None, None, :] - WATER_LOW) * (0.15 + 0.85 * fade)
        h.trails.points = pts.astype(np.float32)
        h.trails.colors = cols.reshape(-1, 2, 3).astype(np.uint8)
        h.trails.visible = True

    def _update_labels(self, view: _ClientView, h: _Handles, sf: SceneFrame, bar_pos: np.ndarray, top: float) -> None:
        if not view.labels_on:
            for lab in h.labels:
                lab.visible = False
            return
        scene = view.client.scene
        for i in range(h.n):
            text = f"{sf.ids[i]}  {sf.E[i]:.0f} mV  {sf.modes[i]}"
            pos = (float(bar_pos[i, 0]), float(bar_pos[i, 1]), float(bar_pos[i, 2] + top + 0.4 * view.scale))
            if i >= len(h.labels):
                h.labels.append(
                    scene.add_label(
                        f"/fleet/labels/{i}",
                        text,
                        position=pos,
                        font_screen_scale=0.75,
                        anchor="bottom-center",
                    )
                )
            else:
                lab = h.labels[i]
                lab.text = text
                lab.position = pos
                lab.visible = True

    def _update_status(self, view: _ClientView, sf: SceneFrame) -> None:
        counts: dict[str, int] = {}
        for m in sf.modes:
            counts[m] = counts.get(m, 0) + 1
        modes = ", ".join(f"{k.lower()} {v}" for k, v in sorted(counts.items()))
        rid = (view.run_id or "")[:8]
        text = f"**{sf.status or '?'}** · run {rid} · t = {sf.t_s:.1f} s · {_h_text(view, sf)}"
        text += f"  \n{len(sf.ids)} boats: {modes}"
        if sf.edits:
            last = sf.edits[-1]
            when = float(last.get("t_s", 0.0))
            text += f"  \nlast applied edit (#{sf.n_edits}, t = {when:.1f} s): `{_short(last.get('edit'))}`"
        if view.gui["status"].content != text:
            view.gui["status"].content = text


def _h_text(view: _ClientView, sf: SceneFrame) -> str:
    """The coverage cost as the page shows it: a percentage of the first value seen (H's own unit, m⁴ x density,
    means little to an operator)."""
    h = float(sf.H) if sf.H is not None else math.nan
    if not math.isfinite(h):
        return "H = —"
    if sf.H0 is not None and math.isfinite(sf.H0):  # the run's own first value (live frames carry it)
        view.h_ref = (view.run_id or "", 0.0, sf.H0)
    elif view.h_ref is None or view.h_ref[0] != view.run_id or sf.t_s < view.h_ref[1]:
        view.h_ref = (view.run_id or "", float(sf.t_s), h)
    _, t0, h0 = view.h_ref
    if h0 <= 0:
        return f"H = {h:.4g}"
    since = "H(0)" if t0 < 0.5 else f"H(t = {t0:.0f} s)"
    return f"H = {100.0 * h / h0:.1f} % of {since}"


def _bbox_region(sf: SceneFrame) -> npt.NDArray[np.float64]:
    """A rectangle around the vehicles, stations and cells (when the run's region is unknown)."""
    pts: list[npt.NDArray[Any]] = [sf.xy, sf.station_xy, sf.edges[:, :, :2].reshape(-1, 2)]
    allp = np.concatenate([p for p in pts if len(p)])
    allp = allp[np.abs(allp).max(axis=1) < 1e6]
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    return np.array([lo, (hi[0], lo[1]), hi, (lo[0], hi[1])], dtype=float)

