"""The live 3D view: a viser server in the same process, on its own port.

World frame of the scene: X east, Y north, Z up (metres); a craft's heading psi (from north,
clockwise) is a rotation of pi/2 - psi about Z of the body mesh (x forward, y port).

A thread updates the scene at ``settings.scene_hz`` from the sessions' latest states, grouping
each update with ``server.atomic()``: per craft a frame (pose) holding the hovercraft meshes
(sent once) and a label (name and speed, sent when the text changes); its track as line
segments in chunks (the open chunk is re-sent when a point is added, every TRACK_DT_S; a new
node every TRACK_CHUNK points, so the bandwidth stays bounded over a long session); a wind
arrow beside each craft.  Each viser client may follow one craft (chase camera): the trainee
page opens the viewer with ``?websocket=ws://host:port/?follow=<session id>``; every client
also gets a "Follow" dropdown.

viser has no authentication: anybody who reaches its port sees the scene (it cannot steer).
"""
from __future__ import annotations

import logging
import math
import threading
import time
from urllib.parse import parse_qs, urlsplit

import numpy as np
import viser

from .craft_mesh import hovercraft_parts

log = logging.getLogger("acv.scene")

TRACK_DT_S = 1.0          # s of simulation between track points
TRACK_CHUNK = 60          # points per track node
CHASE_BACK_M, CHASE_UP_M = 90.0, 45.0
NONE_LABEL = "(overview)"


class ViserPortBusy(RuntimeError):
    pass


def heading_wxyz(psi: float) -> tuple:
    a = 0.5 * (math.pi / 2 - psi)
    return (math.cos(a), 0.0, 0.0, math.sin(a))


def world(xn: float, ye: float, z: float = 0.0) -> np.ndarray:
    """Simulation (x north, y east) -> scene (X east, Y north, Z up)."""
    return np.array([ye, xn, z])


class _Craft:
    def __init__(self, sid: str):
        self.sid = sid
        self.frame = None
        self.label = None
        self.label_text = ""
        self.wind = None
        self.wind_state = None
        self.track_points: list[np.ndarray] = []   # points of the open chunk
        self.track_chunks = 0
        self.last_track_t = -1e9


class Scene:
    def __init__(self, manager, settings):
        self.manager, self.settings = manager, settings
        self.server: viser.ViserServer | None = None
        self.port: int | None = None
        self.crafts: dict[str, _Craft] = {}
        self.follow: dict[int, str | None] = {}        # viser client id -> session id
        self._dropdowns: dict[int, object] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.parts = hovercraft_parts()
        self.updates = 0
        self.update_s = 0.0

    # -- life cycle -------------------------------------------------------------------------
    def start(self) -> None:
        want = self.settings.viser_port
        self.server = viser.ViserServer(host=self.settings.viser_bind, port=want, verbose=False)
        self.port = self.server.get_port()
        if want != 0 and self.port != want:
            self.server.stop()
            raise ViserPortBusy(f"viser port {want} is busy (viser would have moved to {self.port}); "
                                f"free it or choose another with --viser-port")
        s = self.server
        s.gui.configure_theme(show_share_button=False, control_layout="collapsible", dark_mode=False)
        s.scene.set_up_direction("+z")
        s.scene.add_grid("/water", width=6000.0, height=6000.0, cell_size=50.0, section_size=500.0,
                         plane_color=(70, 130, 180), plane_opacity=0.55, cell_color=(150, 190, 220),
                         section_color=(90, 140, 190), fade_distance=3000.0, position=(0.0, 0.0, -0.05))
        s.scene.add_label("/north", "N", position=(0.0, 300.0, 1.0))
        s.initial_camera.position = (0.0, -250.0, 180.0)
        s.initial_camera.look_at = (0.0, 100.0, 0.0)
        s.on_client_connect(self._on_connect)
        s.on_client_disconnect(self._on_disconnect)
        self._thread = threading.Thread(target=self._run, name="acv-scene", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
        if self.server is not None:
            self.server.stop()

    def info(self) -> dict:
        return {"port": self.port, "clients": len(self.follow), "crafts": len(self.crafts),
                "updates": self.updates,
                "update_ms_mean": round(1e3 * self.update_s / self.updates, 3) if self.updates else None}

    # -- clients ----------------------------------------------------------------------------
    def _requested_follow(self, client) -> str | None:
        """The ?follow= of the client's WebSocket URL (viser keeps the connection privately;
        without it the client starts in the overview and picks its craft in the dropdown)."""
        try:
            conn = self.server._websock_server._live_connections[client.client_id]  # noqa: SLF001
            q = parse_qs(urlsplit(conn.request.path).query)
            return q.get("follow", [None])[0]
        except Exception:   # noqa: BLE001 -- private API of viser; optional
            return None

    def _on_connect(self, client) -> None:
        sid = self._requested_follow(client)
        self.follow[client.client_id] = sid if sid in self.manager.sessions else None
        options = self._options()
        current = self._label_of(self.follow[client.client_id])
        dd = client.gui.add_dropdown("Follow", options=options, initial_value=current)
        self._dropdowns[client.client_id] = dd

        @dd.on_update
        def _(_event, cid=client.client_id, dd=dd):
            self.follow[cid] = self._sid_of(dd.value)

    def _on_disconnect(self, client) -> None:
        self.follow.pop(client.client_id, None)
        self._dropdowns.pop(client.client_id, None)

    def _label_of(self, sid: str | None) -> str:
        s = self.manager.sessions.get(sid) if sid else None
        return f"{s.name} [{s.id[:6]}]" if s else NONE_LABEL

    def _sid_of(self, label: str) -> str | None:
        for s in self.manager.list():
            if self._label_of(s.id) == label:
                return s.id
        return None

    def _options(self) -> tuple:
        return (NONE_LABEL, *[self._label_of(s.id) for s in self.manager.list()])

    # -- updates ----------------------------------------------------------------------------
    def _run(self) -> None:
        period = 1.0 / self.settings.scene_hz
        t_next = time.perf_counter()
        known_options = None
        while not self._stop.is_set():
            t_next += period
            delay = t_next - time.perf_counter()
            if delay < -period:                 # far behind: do not burst
                t_next = time.perf_counter()
            elif delay > 0 and self._stop.wait(delay):
                break
            t0 = time.perf_counter()
            try:
                snaps = [s.snapshot() for s in self.manager.list()]
                self.update(snaps)
                opts = self._options()
                if opts != known_options:
                    known_options = opts
                    for dd in list(self._dropdowns.values()):
                        dd.options = opts
            except Exception:   # noqa: BLE001 -- the view must never take the service down
                log.exception("scene update failed")
            self.updates += 1
            self.update_s += time.perf_counter() - t0

    def update(self, snaps: list[dict]) -> None:
        sc = self.server.scene
        live = {s["id"] for s in snaps}
        with self.server.atomic():
            for sid in [k for k in self.crafts if k not in live]:
                self._remove(sid)
            for s in snaps:
                c = self.crafts.get(s["id"]) or self._add(s)
                pos = world(s["x"], s["y"])
                c.frame.position = pos
                c.frame.wxyz = heading_wxyz(s["psi"])
                text = f"{s['name']}  {s['speed'] / 0.514444:.0f} kn"
                if text != c.label_text:
                    c.label.text = text
                    c.label_text = text
                self._wind(c, s, pos)
                self._track(c, s, pos)
        for cid, sid in list(self.follow.items()):
            if sid is None:
                continue
            s = next((x for x in snaps if x["id"] == sid), None)
            client = self.server.get_clients().get(cid)
            if s is None or client is None:
                continue
            pos = world(s["x"], s["y"])
            back = -np.array([math.sin(s["psi"]), math.cos(s["psi"]), 0.0]) * CHASE_BACK_M
            with client.atomic():
                client.camera.look_at = pos
                client.camera.position = pos + back + np.array([0.0, 0.0, CHASE_UP_M])

    def _add(self, s: dict) -> _Craft:
        sc, sid = self.server.scene, s["id"]
        c = _Craft(sid)
        c.frame = sc.add_frame(f"/crafts/{sid}", show_axes=False)
        for part, (v, f, rgb) in self.parts.items():
            sc.add_mesh_simple(f"/crafts/{sid}/{part}", v, f, color=rgb, side="double", flat_shading=True)
        c.label = sc.add_label(f"/crafts/{sid}/label", s["name"], position=(0.0, 0.0, 12.0),
                               anchor="bottom-center")
        self.crafts[sid] = c
        return c

    def _remove(self, sid: str) -> None:
        c = self.crafts.pop(sid)
        self.server.scene.remove_by_name(f"/crafts/{sid}")
        self.server.scene.remove_by_name(f"/tracks/{sid}")
        self.server.scene.remove_by_name(f"/wind/{sid}")

    def _wind(self, c: _Craft, s: dict, pos: np.ndarray) -> None:
        spd, frm = s["wind"]
        key = (round(spd, 1), round(math.degrees(frm)))
        if c.wind is None:
            # A unit arrow along +X; posed and scaled below.
            c.wind = self.server.scene.add_arrows(f"/wind/{c.sid}", np.array([[[-0.5, 0, 0], [0.5, 0, 0]]]),
                                                  (30, 60, 200), shaft_radius=0.04, head_radius=0.12,
                                                  head_length=0.3, scale=1.0, visible=False)
        if key != c.wind_state:
            c.wind_state = key
            # The wind blows *toward* frm + pi; in the scene that direction has the angle
            # pi/2 - (frm + pi) from +X.
            a = 0.5 * (math.pi / 2 - (frm + math.pi))
            c.wind.wxyz = (math.cos(a), 0.0, 0.0, math.sin(a))
            c.wind.scale = 8.0 + 6.0 * spd
            c.wind.visible = spd > 0.05
        c.wind.position = pos + np.array([0.0, 0.0, 18.0])

    def _track(self, c: _Craft, s: dict, pos: np.ndarray) -> None:
        if s["t"] - c.last_track_t < TRACK_DT_S:
            return
        c.last_track_t = s["t"]
        p = pos + np.array([0.0, 0.0, 0.3])
        c.track_points.append(p)
        if len(c.track_points) < 2:
            return
        pts = np.array(c.track_points)
        segs = np.stack([pts[:-1], pts[1:]], axis=1)
        self.server.scene.add_line_segments(f"/tracks/{c.sid}/{c.track_chunks}", segs, (250, 250, 90),
                                            thickness=3.0, thickness_units="screen")
        if len(c.track_points) >= TRACK_CHUNK:
            c.track_chunks += 1
            c.track_points = [c.track_points[-1]]
