"""The live 3D view: a viser server in the same process, on its own port.

World frame of the scene: X east, Y north, Z up (metres); a craft's heading psi (from north,
clockwise) is a rotation of pi/2 - psi about Z of the body mesh (x forward, y port).

A thread updates the scene at ``settings.scene_hz`` (IDLE_HZ while no viewer is connected: the
scene is kept for the next viewer, which wakes the thread at once) from the sessions' latest states, grouping
each update with ``server.atomic()``: the hovercraft meshes of all crafts as instanced meshes
(one node per hull part: an update of every pose is a few messages, whatever the number of
crafts); the wind arrows of all crafts as one node; per craft a label (name and speed, within a
budget of LABEL_BUDGET_HZ label updates per second); the tracks as line segments in chunks (the
open chunk of all crafts is one node re-sent when points are added, every TRACK_DT_S; every
TRACK_CHUNK points it is frozen into a node of its own, so the bandwidth stays bounded over a
long session).  Each viser client may follow one craft (chase camera): the trainee
page opens the viewer with ``?websocket=ws://host:port/?follow=<session id>``; every client
also gets a "Follow" dropdown.

A world to the horizon: each client has its own sea (an opaque "infinite" viser grid, whose
plane reaches its fade distance from the camera) placed under the craft it follows, or under
the middle of the fleet in the overview, snapped to the grid's sections so the lines stay put in
the world; a haze (fog) of the horizon's colour where the sea meets the sky, and a sky gradient
behind everything; the camera's near and far planes follow the distance it looks over.  The
overview ("(all craft)") frames every craft whatever their spread (tested at 20 km, made for
100 km): the camera stands back by the spread over the field of view, and each craft gets a
mast (a screen-thick line) so that it shows when its hull is smaller than a pixel.  The craft a
client follows has a ring round it and its own track in its own colour (magenta; the others'
tracks are yellow), both nodes of that client alone.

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

from sim.units import KNOT

from .craft_mesh import hovercraft_parts

log = logging.getLogger("acv.scene")

TRACK_DT_S = 1.0          # s between track points
IDLE_HZ = 2.0             # scene updates per second while no viewer is connected (>= 1 / TRACK_DT_S)
LABEL_BUDGET_HZ = 300.0   # label updates per second, all crafts together (labels lag when many)
LABEL_UP = np.array([0.0, 0.0, 12.0])
TRACK_UP = np.array([0.0, 0.0, 0.3])
WIND_UP = np.array([0.0, 0.0, 4.0])
WIND_GAP_M = 22.0        # from the craft's centre to the arrow's tip
WIND_ARROW_M_PER_MPS = 6.0
WIND_ARROW_M = 12.0
TRACK_CHUNK = 30          # points per frozen track node
SCENE_TRACK_S = 900.0     # the 3D view shows the last 15 min of each track (the chart 2 h, the recording all)
SCENE_TRACK_POINTS = int(SCENE_TRACK_S / TRACK_DT_S)
CHASE_BACK_M, CHASE_UP_M = 90.0, 45.0
SEA_RGB = (38, 92, 132)          # the water
HAZE_RGB = (196, 218, 234)       # the sky at the horizon (and the fog)
SKY_TOP_RGB = (84, 150, 212)     # the sky overhead
OWN_RGB = (255, 70, 220)         # the followed craft's ring and track
TRACK_RGB = (250, 250, 90)       # every craft's track
CHASE_SEA_M = 40000.0            # fade distance of the sea around a chase camera (the horizon is ~24 km)
OWN_TRACK_CHUNK = 120            # points per frozen node of a client's own track
OVERVIEW_ELEVATION = math.radians(55.0)
NONE_LABEL = "(free camera)"
ALL_LABEL = "(all craft)"
ALL = "*"                 # follow value: frame all the crafts


class ViserPortBusy(RuntimeError):
    pass


def heading_wxyz(psi: float) -> tuple:
    a = 0.5 * (math.pi / 2 - psi)
    return (math.cos(a), 0.0, 0.0, math.sin(a))


def world(xn: float, ye: float, z: float = 0.0) -> np.ndarray:
    """Simulation (x north, y east) -> scene (X east, Y north, Z up)."""
    return np.array([ye, xn, z])


def sky_image(h: int = 256) -> np.ndarray:
    """The background: the sky from overhead (top) to the haze at the horizon (middle and below)."""
    t = np.clip(np.linspace(0.0, 1.0, h) / 0.55, 0.0, 1.0)[:, None] ** 0.8
    col = (1 - t) * np.array(SKY_TOP_RGB) + t * np.array(HAZE_RGB)
    return np.repeat(col[:, None, :], 4, axis=1).astype(np.uint8)


def overview_camera(pos: np.ndarray, fov: float = math.radians(75.0), aspect: float = 16 / 9) -> tuple:
    """(look_at, camera position, distance) that frame every point of ``pos`` (N, 3), seen from
    the south at OVERVIEW_ELEVATION; ``fov`` the vertical field of view [rad]."""
    c = pos.mean(axis=0)
    r = max(80.0, float(np.max(np.linalg.norm(pos[:, :2] - c[:2], axis=1))))
    half = min(fov / 2, math.atan(math.tan(fov / 2) * min(aspect, 1e3)))   # the narrower half-angle
    dist = 1.35 * r / math.tan(half) + 40.0
    back = np.array([0.0, -math.cos(OVERVIEW_ELEVATION), math.sin(OVERVIEW_ELEVATION)])
    return c, c + back * dist, dist


def ring_segments(radius: float, n: int = 48, z: float = 0.6) -> np.ndarray:
    a = np.linspace(0.0, 2 * math.pi, n + 1)
    p = np.stack([radius * np.cos(a), radius * np.sin(a), np.full_like(a, z)], axis=1)
    return np.stack([p[:-1], p[1:]], axis=1)


class _View:
    """One viser client's own nodes: its sea, the ring round the craft it follows, its own track."""

    def __init__(self):
        self.sea = None
        self.sea_fade = 0.0
        self.sea_cell = 50.0
        self.sea_at = None
        self.fog = None
        self.ring = None
        self.ring_r = 0.0
        self.masts = None
        self.masts_t = -1e9
        self.track_sid = None
        self.track_from = 0
        self.track_n = 0
        self.track_nodes: list = []
        self.clip = None


class _Craft:
    """A craft's label and its track: the last ``cap`` points (scene frame) in a fixed array, so
    that a session's memory in the scene does not grow with its age.  Point indices are absolute
    (counted from the craft's first point): ``base`` is the index of the oldest point kept."""

    def __init__(self, sid: str, cap: int | None = None):
        self.sid = sid
        self.label = None
        self.label_text = ""
        self.cap = max(SCENE_TRACK_POINTS if cap is None else cap, 2 * TRACK_CHUNK)
        self.pts = np.empty((self.cap + TRACK_CHUNK, 3))
        self.n = 0                                # points held
        self.base = 0                             # absolute index of pts[0]
        self.open_from = 0                        # first point of the open (unfrozen) part

    def end(self) -> int:
        return self.base + self.n

    def add(self, p) -> None:
        if self.n == len(self.pts):               # full: the oldest chunk goes
            self.pts[:-TRACK_CHUNK] = self.pts[TRACK_CHUNK:]
            self.n -= TRACK_CHUNK
            self.base += TRACK_CHUNK
        self.pts[self.n] = p
        self.n += 1

    def points(self, a: int, b: int) -> np.ndarray:
        """Points a..b-1 (absolute), those still held."""
        return self.pts[max(0, a - self.base):max(0, b - self.base)]


class Scene:
    def __init__(self, manager, settings):
        self.manager, self.settings = manager, settings
        self.server: viser.ViserServer | None = None
        self.port: int | None = None
        self.crafts: dict[str, _Craft] = {}
        self.follow: dict[int, str | None] = {}        # viser client id -> session id
        self._dropdowns: dict[int, object] = {}
        self._stop = threading.Event()
        self._wake = threading.Event()          # set by stop() and by a viewer connecting
        self._thread: threading.Thread | None = None
        self.parts = hovercraft_parts()
        self.updates = 0
        self.update_s = 0.0
        self._hulls: list = []          # one instanced mesh per hull part, all crafts
        self._arrows = None             # the wind arrows, all crafts
        self._batch_ids: tuple = ()
        self._label_next = 0
        self._track_t = -1e9
        self._track_n = 0
        self._frozen: dict[str, dict] = {}   # node name -> {session id: (first, end) point index}
        self._frozen_count = 0
        self.views: dict[int, _View] = {}       # viser client id -> its own nodes
        self.view_ids: dict[str, int] = {}      # ?view= of a client's URL -> viser client id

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
        s.gui.configure_theme(show_share_button=False, dark_mode=False)
        s.scene.set_up_direction("+z")
        # No shadow maps: with software WebGL a frame of the trainee's view took about 40 % longer
        # with them (the viewer drew 4.0-4.6 frames/s with shadows, 6.0-6.1 without, at 1280x720,
        # load 7; without the environment map too, 6.3: kept). The craft floats on its cushion;
        # its shadow on the sea is not what a trainee steers by.
        s.scene.configure_default_lights(enabled=True, cast_shadow=False)
        s.scene.set_background_image(sky_image(), format="png")
        s.scene.add_label("/north", "N", position=(0.0, 300.0, 1.0))
        s.initial_camera.position = (0.0, -250.0, 180.0)
        s.initial_camera.look_at = (0.0, 100.0, 0.0)
        from .scene_exercises import SceneryLayer     # the exercises' scenery (issue 13)
        self._scenery = SceneryLayer(s.scene)
        s.on_client_connect(self._on_connect)
        s.on_client_disconnect(self._on_disconnect)
        self._thread = threading.Thread(target=self._run, name="acv-scene", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(5)
        if self.server is not None:
            self.server.stop()

    def info(self) -> dict:
        return {"port": self.port, "clients": len(self.follow), "crafts": len(self.crafts),
                "updates": self.updates,
                "update_ms_mean": round(1e3 * self.update_s / self.updates, 3) if self.updates else None}

    # -- clients ----------------------------------------------------------------------------
    def _query(self, client) -> dict:
        """The query of the client's WebSocket URL (viser keeps the connection privately)."""
        try:
            conn = self.server._websock_server._live_connections[client.client_id]  # noqa: SLF001
            return parse_qs(urlsplit(conn.request.path).query)
        except Exception:   # noqa: BLE001 -- private API of viser; optional
            return {}

    def _requested_follow(self, client) -> str | None:
        """The ?follow= of the client's WebSocket URL (without it the client starts in the
        overview and picks its craft in the dropdown)."""
        return self._query(client).get("follow", [None])[0]

    def set_view(self, view_id: str, follow: str) -> bool:
        """Point the viser client opened with ``?view=view_id`` at a session id or ALL (the
        trainee page's "3D" / "3D all" buttons, without reloading the viewer).  False when no
        such client is connected."""
        cid = self.view_ids.get(view_id)
        if cid is None or cid not in self.follow:
            return False
        self.follow[cid] = follow
        dd = self._dropdowns.get(cid)
        if dd is not None:
            try:
                dd.value = self._label_of(follow)
            except Exception:   # noqa: BLE001 -- the label is not among the options yet
                pass
        return True

    def _on_connect(self, client) -> None:
        view_id = self._query(client).get("view", [None])[0]
        if view_id:
            self.view_ids[view_id[:64]] = client.client_id
        sid = self._requested_follow(client)
        self.follow[client.client_id] = sid if sid in self.manager.sessions else ALL
        options = self._options()
        current = self._label_of(self.follow[client.client_id])
        dd = client.gui.add_dropdown("Follow", options=options, initial_value=current)
        self._dropdowns[client.client_id] = dd

        @dd.on_update
        def _(_event, cid=client.client_id, dd=dd):
            self.follow[cid] = self._sid_of(dd.value)

        self._wake.set()             # leave the idle rate at once

    def _on_disconnect(self, client) -> None:
        self.follow.pop(client.client_id, None)
        self._dropdowns.pop(client.client_id, None)
        self.views.pop(client.client_id, None)
        for k in [k for k, v in self.view_ids.items() if v == client.client_id]:
            self.view_ids.pop(k, None)

    def _label_of(self, sid: str | None) -> str:
        if sid == ALL:
            return ALL_LABEL
        s = self.manager.sessions.get(sid) if sid else None
        return f"{s.name} [{s.id[:6]}]" if s else NONE_LABEL

    def _sid_of(self, label: str) -> str | None:
        if label == ALL_LABEL:
            return ALL
        for s in self.manager.list():
            if self._label_of(s.id) == label:
                return s.id
        return None

    def _options(self) -> tuple:
        return (ALL_LABEL, NONE_LABEL, *[self._label_of(s.id) for s in self.manager.list()])

    # -- updates ----------------------------------------------------------------------------
    def _run(self) -> None:
        known_options = None
        t_next = time.perf_counter()
        while not self._stop.is_set():
            # Nobody watching: IDLE_HZ (the tracks' points, TRACK_DT_S apart, are still all taken);
            # a viewer connecting wakes the loop for an update at once.
            period = 1.0 / (self.settings.scene_hz if self.follow else min(IDLE_HZ, self.settings.scene_hz))
            t_next += period
            delay = t_next - time.perf_counter()
            if delay < -period:                 # far behind: do not burst
                t_next = time.perf_counter()
            elif delay > 0 and self._wake.wait(delay):
                self._wake.clear()
                if self._stop.is_set():
                    break
                t_next = time.perf_counter()
            t0 = time.perf_counter()
            try:
                snaps = [s.snapshot() for s in self.manager.list()]
                self.update(snaps)
                if getattr(self, "exercises", None) is not None:      # set by app/main.py
                    with self.server.atomic():
                        self._scenery.update(self.exercises)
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
        """One scene update from the sessions' snapshots (scene thread)."""
        ids = tuple(s["id"] for s in snaps)
        n = len(snaps)
        pos = np.array([world(s["x"], s["y"]) for s in snaps]).reshape(n, 3)
        wxyz = np.array([heading_wxyz(s["psi"]) for s in snaps]).reshape(n, 4)
        now = time.perf_counter()
        # Labels: a round-robin share of the crafts per update, within LABEL_BUDGET_HZ overall.
        per_update = max(1, int(LABEL_BUDGET_HZ / self.settings.scene_hz))
        if n <= per_update:
            label_ids = set(ids)
        else:
            k0 = self._label_next % n
            label_ids = {ids[(k0 + j) % n] for j in range(per_update)}
            self._label_next = (k0 + per_update) % n
        with self.server.atomic():
            for sid in [k for k in self.crafts if k not in ids]:
                self._remove(sid)
            if ids != self._batch_ids:
                self._rebuild_batches(ids, pos, wxyz)
            elif n:
                for h in self._hulls:
                    h.batched_positions = pos
                    h.batched_wxyzs = wxyz
            if n:
                self._winds(snaps, pos)
            for s, p in zip(snaps, pos):
                c = self.crafts.get(s["id"]) or self._add(s, p)
                if s["id"] in label_ids:
                    c.label.position = p + LABEL_UP
                    text = f"{s['name']}  {s['speed'] / KNOT:.0f} kn"
                    if text != c.label_text:
                        c.label.text = text
                        c.label_text = text
            self._tracks(ids, pos, now)
        self._cameras(snaps, pos)

    def _rebuild_batches(self, ids: tuple, pos: np.ndarray, wxyz: np.ndarray) -> None:
        """(Re)create the instanced hull meshes and the wind arrows when the crafts change."""
        sc = self.server.scene
        for h in self._hulls:
            h.remove()
        self._hulls = []
        if self._arrows is not None:
            self._arrows.remove()
            self._arrows = None
        self._batch_ids = ids
        if not ids:
            return
        for part, (v, f, rgb) in self.parts.items():
            self._hulls.append(sc.add_batched_meshes_simple(
                f"/crafts/{part}", v, f, batched_wxyzs=wxyz, batched_positions=pos,
                batched_colors=rgb, side="double", flat_shading=True, lod="off"))

    def _winds(self, snaps: list[dict], pos: np.ndarray) -> None:
        """An arrow beside each craft in wind, on the side the wind comes from, pointing where
        it blows to, its length growing with the speed (one node for all crafts; none in calm)."""
        pts = []
        for s, p in zip(snaps, pos):
            spd, frm = s["wind"]
            if spd <= 0.05:
                continue
            to = frm + math.pi                         # the direction the wind blows toward
            u = np.array([math.sin(to), math.cos(to), 0.0])
            length = WIND_ARROW_M + WIND_ARROW_M_PER_MPS * spd
            tip = p - u * WIND_GAP_M + WIND_UP
            pts.append((tip - u * length, tip))
        if not pts:
            if self._arrows is not None:
                self._arrows.remove()
                self._arrows = None
            return
        pts = np.array(pts)
        if self._arrows is None or len(self._arrows.points) != len(pts):
            if self._arrows is not None:
                self._arrows.remove()
            self._arrows = self.server.scene.add_arrows("/wind", pts, (235, 60, 40), shaft_radius=1.2,
                                                        head_radius=3.2, head_length=7.0)
        else:
            self._arrows.points = pts

    def _cameras(self, snaps: list[dict], pos: np.ndarray) -> None:
        index = {s["id"]: j for j, s in enumerate(snaps)}
        clients = None
        now = time.perf_counter()
        for cid, sid in list(self.follow.items()):
            clients = clients or self.server.get_clients()
            client = clients.get(cid)
            if client is None:
                continue
            view = self.views.setdefault(cid, _View())
            j = index.get(sid) if sid and sid != ALL else None
            try:
                with client.atomic():
                    if sid == ALL and len(pos):
                        try:
                            fov, aspect = float(client.camera.fov), float(client.camera.aspect)
                        except Exception:   # noqa: BLE001 -- the camera state is not known yet
                            fov, aspect = math.radians(75.0), 16 / 9
                        look, cam, dist = overview_camera(pos, fov, aspect)
                        client.camera.look_at = look
                        client.camera.position = cam
                        self._world(client, view, look, dist, overview=True)
                        self._masts(client, view, pos, dist, now)
                    elif j is not None:
                        psi = snaps[j]["psi"]
                        back = -np.array([math.sin(psi), math.cos(psi), 0.0]) * CHASE_BACK_M
                        client.camera.look_at = pos[j]
                        client.camera.position = pos[j] + back + np.array([0.0, 0.0, CHASE_UP_M])
                        self._world(client, view, pos[j], math.hypot(CHASE_BACK_M, CHASE_UP_M), overview=False)
                        self._masts(client, view, None, 0.0, now)
                    self._own(client, view, sid if j is not None else None, pos[j] if j is not None else None,
                              math.hypot(CHASE_BACK_M, CHASE_UP_M))
            except Exception:   # noqa: BLE001 -- a client that just left
                log.debug("camera update of client %s failed", cid, exc_info=True)

    def _world(self, client, view: _View, at: np.ndarray, dist: float, overview: bool) -> None:
        """The client's sea under ``at`` (snapped to the sections), reaching well beyond what the
        camera at ``dist`` sees; the haze and the clipping planes for that distance."""
        fade = max(CHASE_SEA_M, 6.0 * dist)
        if view.sea is None or not (fade <= view.sea_fade <= 2.5 * fade):
            if view.sea is not None:
                view.sea.remove()
            view.sea_fade = fade * 1.5
            view.sea_at = None
            view.sea_cell = 50.0 if view.sea_fade < 1.0e5 else 500.0     # coarser lines over a wide view
            view.sea = client.scene.add_grid(
                "/sea", width=2.0, height=2.0, infinite_grid=True, cell_size=view.sea_cell,
                section_size=10.0 * view.sea_cell,
                plane_color=SEA_RGB, plane_opacity=1.0, cell_color=(78, 132, 170), section_color=(120, 170, 205),
                cell_thickness=1.0, section_thickness=1.2, fade_distance=view.sea_fade, fade_strength=0.25,
                shadow_opacity=0.0, position=(0.0, 0.0, -0.05))
        sec = 10.0 * view.sea_cell
        snap = (round(float(at[0]) / sec) * sec, round(float(at[1]) / sec) * sec)
        if snap != view.sea_at:
            view.sea_at = snap
            view.sea.position = (snap[0], snap[1], -0.05)
        fog = (0.25 * view.sea_fade, 0.8 * view.sea_fade) if not overview else (3.0 * dist, 8.0 * dist)
        if view.fog is None or abs(fog[1] - view.fog[1]) > 0.2 * view.fog[1]:
            view.fog = fog
            client.scene.configure_fog(fog[0], fog[1], color=HAZE_RGB)
        clip = (max(0.5, dist / 400.0), max(2.0e5, 12.0 * dist))
        if view.clip is None or abs(clip[1] - view.clip[1]) > 0.2 * view.clip[1]:
            view.clip = clip
            client.camera.near, client.camera.far = clip

    def _masts(self, client, view: _View, pos, dist: float, now: float) -> None:
        """In the overview, a mast on each craft (screen-thick lines, tall with the distance)."""
        if pos is None or not len(pos):
            if view.masts is not None:
                view.masts.remove()
                view.masts = None
            return
        if now - view.masts_t < 0.5 and view.masts is not None:
            return
        view.masts_t = now
        h = 0.08 * dist
        seg = np.stack([pos, pos + np.array([0.0, 0.0, h])], axis=1)
        view.masts = client.scene.add_line_segments("/overview/masts", seg, (255, 120, 40), thickness=4.0, thickness_units="screen")

    def _own(self, client, view: _View, sid: str | None, p, dist: float) -> None:
        """The ring round the followed craft and its track in OWN_RGB (this client's nodes)."""
        if sid != view.track_sid:
            for h in view.track_nodes:
                h.remove()
            view.track_nodes = []
            view.track_sid, view.track_n = sid, 0
            c = self.crafts.get(sid) if sid else None
            view.track_from = 0 if c is None else max(c.base, c.end() - 3600)
            if sid is None and view.ring is not None:
                view.ring.remove()
                view.ring = None
        if sid is None or p is None:
            return
        if view.ring is None:
            view.ring = client.scene.add_line_segments("/own/ring", ring_segments(24.0), OWN_RGB, thickness=3.0, thickness_units="screen")
        view.ring.position = p
        c = self.crafts.get(sid)
        if c is None or c.end() == view.track_n:
            return
        view.track_n = c.end()
        pts = c.points(view.track_from, c.end()) + np.array([0.0, 0.0, 0.2])
        if len(pts) >= 2:
            seg = np.stack([pts[:-1], pts[1:]], axis=1)
            if len(pts) >= OWN_TRACK_CHUNK:           # freeze it into a node of its own
                view.track_nodes.append(client.scene.add_line_segments(
                    f"/own/track/{view.track_from}", seg, OWN_RGB, thickness=4.0, thickness_units="screen"))
                client.scene.remove_by_name("/own/track/open")
                view.track_from = c.end() - 1
                while len(view.track_nodes) * OWN_TRACK_CHUNK > c.cap:     # as old as the scene's tracks
                    view.track_nodes.pop(0).remove()
            else:
                client.scene.add_line_segments("/own/track/open", seg, OWN_RGB, thickness=4.0, thickness_units="screen")

    def _add(self, s: dict, p: np.ndarray) -> _Craft:
        c = _Craft(s["id"])
        c.label = self.server.scene.add_label(f"/labels/{s['id']}", s["name"], position=p + LABEL_UP,
                                              anchor="bottom-center")
        self.crafts[s["id"]] = c
        return c

    def _remove(self, sid: str) -> None:
        self.crafts.pop(sid)
        self.server.scene.remove_by_name(f"/labels/{sid}")
        self._drop_track(sid)

    def _tracks(self, ids: tuple, pos: np.ndarray, now: float) -> None:
        """Every TRACK_DT_S, add each craft's position to its track.  The recent segments of all
        crafts are one node, re-sent when points are added; every TRACK_CHUNK points they are
        frozen into a node of their own (never re-sent), so the bytes per update stay bounded."""
        if now - self._track_t < TRACK_DT_S:
            return
        self._track_t = now
        for sid, p in zip(ids, pos):
            self.crafts[sid].add(p + TRACK_UP)
        self._track_n += 1
        ranges = {sid: (c.open_from, c.end()) for sid, c in self.crafts.items()}
        if self._track_n >= TRACK_CHUNK:
            name = f"/tracks/{self._frozen_count}"
            self._frozen_count += 1
            self._frozen[name] = ranges
            self._track_node(name, ranges)
            for c in self.crafts.values():
                c.open_from = c.end() - 1
            self._track_n = 0
            self.server.scene.remove_by_name("/tracks/open")
            self._drop_old_nodes()
        else:
            self._track_node("/tracks/open", ranges)

    def _track_node(self, name: str, ranges: dict) -> None:
        segs = []
        for sid, (a, b) in ranges.items():
            c = self.crafts.get(sid)
            if c is not None and b - a >= 2:
                p = c.points(a, b)
                segs.append(np.stack([p[:-1], p[1:]], axis=1))
        if segs:
            self.server.scene.add_line_segments(name, np.concatenate(segs), TRACK_RGB,
                                                thickness=3.0, thickness_units="screen")
        else:
            self.server.scene.remove_by_name(name)

    def _drop_old_nodes(self) -> None:
        """Frozen nodes whose points every craft has dropped (older than SCENE_TRACK_S) go, oldest
        first, so that the scene's nodes (which viser keeps for new clients) stay bounded."""
        for name, ranges in list(self._frozen.items()):
            if any(sid in self.crafts and b > self.crafts[sid].base + 1 for sid, (a, b) in ranges.items()):
                break
            self.server.scene.remove_by_name(name)
            self._frozen.pop(name)

    def _drop_track(self, sid: str) -> None:
        """Re-send the frozen nodes that held the track of a craft that left."""
        for name, ranges in list(self._frozen.items()):
            if sid in ranges:
                ranges.pop(sid)
                self._track_node(name, ranges)
