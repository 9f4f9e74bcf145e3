"""Exercise scenery in the 3D view (viser): drawn by app/training/scene.py's thread.

Every exercise that some session runs has its static scenery once in the scene (nodes under
``/exercise/<id>/``): the lane (its edges), the beach line with a strip of sand, markers (buoys),
the gates (two posts and the line between them, orange), the stop box (its outline) and the
landing zone; every session that runs an exercise with a ship has its own ship (``/ship/<session
id>``), placed at that session's exercise time (sessions run their exercises at different times).
Scene frame: X east, Y north, Z up (app/training/scene.py); a ship's mesh is in body axes (x
forward, y to port, z up) turned by the scene's ``heading_wxyz``.
"""
from __future__ import annotations

import math

import numpy as np

from sim.units import KNOT

from .craft_mesh import box, merge

GATE_RGB = (255, 150, 40)
LANE_RGB = (150, 215, 255)
SAND_RGB = (226, 205, 140)
BOX_RGB = (255, 255, 255)
MARKER_RGB = (255, 216, 74)
SHIP_RGB = (128, 138, 148)
POST_H = 8.0


def ship_mesh(length: float, beam: float, well_deck=None, freeboard: float = 12.0):
    """A ship as boxes, body axes (x forward, y port): the hull, with the well deck (open at the
    stern, its floor at the water) cut out of it."""
    L2 = length / 2
    if well_deck is None:
        return merge(box(0.0, 0.0, freeboard / 2, length, beam, freeboard))
    w, d = well_deck.width_m, well_deck.length_m
    side = (beam - w) / 2
    fwd = length - d
    return merge(box(L2 - fwd / 2, 0.0, freeboard / 2, fwd, beam, freeboard),             # forward of the well deck
                 box(-L2 + d / 2, w / 2 + side / 2, freeboard / 2, d, side, freeboard),    # port wall
                 box(-L2 + d / 2, -(w / 2 + side / 2), freeboard / 2, d, side, freeboard))  # starboard wall


def _w(p, z: float = 0.0) -> list:
    """[x_m north, y_m east] -> scene [X east, Y north, Z]."""
    return [p[1], p[0], z]


def _segments(points, z: float = 0.5, closed: bool = False) -> np.ndarray:
    pts = [_w(p, z) for p in points]
    if closed:
        pts.append(pts[0])
    return np.array([[pts[i], pts[i + 1]] for i in range(len(pts) - 1)], dtype=np.float32)


def _offset(polyline, d: float) -> list:
    """The polyline moved d metres to its starboard side (walking along it), per segment."""
    out = []
    for (x0, y0), (x1, y1) in zip(polyline[:-1], polyline[1:]):
        n = math.hypot(x1 - x0, y1 - y0) or 1.0
        sx, sy = -(y1 - y0) / n, (x1 - x0) / n          # starboard of north-going: east
        out.append(((x0 + d * sx, y0 + d * sy), (x1 + d * sx, y1 + d * sy)))
    return out


def static_nodes(scene, ex) -> list:
    """Add the exercise's static scenery to ``scene`` (a viser SceneApi); returns the handles."""
    base = f"/exercise/{ex.id}"
    out = []
    sc = ex.scenery
    if sc.lane is not None:
        for k, sgn in enumerate((1.0, -1.0)):
            segs = [s for s in _offset(sc.lane.centerline, sgn * sc.lane.width_m / 2)]
            pts = np.array([[_w(a, 0.3), _w(b, 0.3)] for a, b in segs], dtype=np.float32)
            out.append(scene.add_line_segments(f"{base}/lane/{k}", pts, LANE_RGB, thickness=2.0,
                                               thickness_units="screen"))
    if sc.beach is not None:
        out.append(scene.add_line_segments(f"{base}/beach/line", _segments(sc.beach.line, 0.4), SAND_RGB,
                                           thickness=5.0, thickness_units="screen"))
        sgn = 1.0 if sc.beach.land == "right" else -1.0
        for k, (a, b) in enumerate(zip(sc.beach.line[:-1], sc.beach.line[1:])):
            n = math.hypot(b[0] - a[0], b[1] - a[1]) or 1.0
            width = 150.0
            sx, sy = sgn * -(b[1] - a[1]) / n * width, sgn * (b[0] - a[0]) / n * width
            quad = [a, b, (b[0] + sx, b[1] + sy), (a[0] + sx, a[1] + sy)]
            v = np.array([_w(p, 0.2) for p in quad], dtype=np.float32)
            f = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)
            out.append(scene.add_mesh_simple(f"{base}/beach/sand{k}", v, f, color=SAND_RGB, side="double"))
    for k, m in enumerate(sc.markers):
        out.append(scene.add_cylinder(f"{base}/marker/{k}", radius=1.5, height=3.0, color=MARKER_RGB,
                                      position=tuple(_w(m.at, 1.5))))
        out.append(scene.add_label(f"{base}/marker/{k}/label", m.name, position=tuple(_w(m.at, 6.0))))
    for o in ex.objectives:
        if o.type in ("gate", "beach_landing"):
            rgb = GATE_RGB if o.type == "gate" else SAND_RGB
            out.append(scene.add_line_segments(f"{base}/{o.id}/line", _segments([o.a, o.b], 0.5), rgb,
                                               thickness=3.0, thickness_units="screen"))
            posts = np.array([[_w(p, 0.0), _w(p, POST_H)] for p in (o.a, o.b)], dtype=np.float32)
            out.append(scene.add_line_segments(f"{base}/{o.id}/posts", posts, rgb, thickness=6.0,
                                               thickness_units="screen"))
            mid = ((o.a[0] + o.b[0]) / 2, (o.a[1] + o.b[1]) / 2)
            out.append(scene.add_label(f"{base}/{o.id}/label", o.label or o.id, position=tuple(_w(mid, POST_H + 2))))
        elif o.type == "stop_in_box":
            h = math.radians(o.heading_deg)
            f, s = (math.cos(h), math.sin(h)), (-math.sin(h), math.cos(h))
            c = o.center
            corners = [(c[0] + a * f[0] + b * s[0], c[1] + a * f[1] + b * s[1])
                       for a, b in ((-o.length_m / 2, -o.width_m / 2), (o.length_m / 2, -o.width_m / 2),
                                    (o.length_m / 2, o.width_m / 2), (-o.length_m / 2, o.width_m / 2))]
            out.append(scene.add_line_segments(f"{base}/{o.id}/box", _segments(corners, 0.5, closed=True), BOX_RGB,
                                               thickness=3.0, thickness_units="screen"))
            out.append(scene.add_label(f"{base}/{o.id}/label", o.label or "stop box", position=tuple(_w(c, 6.0))))
    return out


class SceneryLayer:
    """Keeps the scene's exercise scenery in step with the sessions that run exercises."""

    def __init__(self, scene):
        self.scene = scene                      # viser SceneApi (server.scene)
        self.static: dict[str, list] = {}       # exercise id -> handles
        self.ships: dict[str, object] = {}      # session id -> ship mesh handle

    def update(self, service) -> None:
        from .scene import heading_wxyz
        want, ships = {}, {}
        for sid, run in list(service.runs.items()):
            ex = run.exercise
            want[ex.id] = ex
            if ex.scenery.ship is not None:
                t = (run.last_t - run.t0) if (run.t0 is not None and run.last_t is not None) else 0.0
                ships[sid] = (ex.scenery.ship, t)
        for eid in [e for e in self.static if e not in want]:
            for h in self.static.pop(eid):
                h.remove()
        for eid, ex in want.items():
            if eid not in self.static:
                self.static[eid] = static_nodes(self.scene, ex)
        for sid in [s for s in self.ships if s not in ships]:
            self.ships.pop(sid).remove()
        for sid, (sh, t) in ships.items():
            h = math.radians(sh.heading_deg)
            d = sh.speed_kn * KNOT * max(0.0, t)
            pos = np.array(_w((sh.start[0] + d * math.cos(h), sh.start[1] + d * math.sin(h))), dtype=np.float32)
            node = self.ships.get(sid)
            if node is None:
                v, f = ship_mesh(sh.length_m, sh.beam_m, sh.well_deck)
                node = self.ships[sid] = self.scene.add_mesh_simple(f"/ship/{sid}", v, f, color=SHIP_RGB,
                                                                    wxyz=heading_wxyz(h), position=pos)
            else:
                node.position = pos
