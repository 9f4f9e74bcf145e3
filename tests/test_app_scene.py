"""The viser scene without a browser: a real ViserServer on a free port, updated by hand."""
from __future__ import annotations

import socket

import numpy as np
import pytest

from app.training import scene as S
from app.training.sessions import SessionManager
from app.core.settings import load_settings
from sim.wind import WindScenario


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def scene(monkeypatch):
    monkeypatch.setattr(S, "TRACK_DT_S", 0.0)        # a track point every update
    monkeypatch.setattr(S, "TRACK_CHUNK", 5)
    m = SessionManager()
    sc = S.Scene(m, load_settings({"viser_port": free_port(), "port": free_port()}, env={}))
    sc.start()
    sc._stop.set()                                   # drive updates by hand, not by the thread
    sc._thread.join()
    yield m, sc
    sc.server.stop()


def snaps(m):
    return [s.snapshot() for s in m.list()]


def test_scene_tracks_labels_winds_and_removal(scene):
    m, sc = scene
    a = m.create("alpha")
    b = m.create("bravo", heading_deg=90.0, wind=WindScenario(5.0, 45.0))
    for _ in range(12):
        m.step_all()
        sc.update(snaps(m))
    assert set(sc.crafts) == {a.id, b.id}
    assert len(sc._hulls) == len(sc.parts) and sc._batch_ids == (a.id, b.id)
    assert sc._hulls[0].batched_positions.shape == (2, 3)
    assert sc.crafts[b.id].label_text.startswith("bravo") and "kn" in sc.crafts[b.id].label_text
    assert sc._arrows is not None and len(sc._arrows.points) == 1     # only bravo has wind
    assert sc.crafts[a.id].n == 12 and sc.crafts[a.id].end() == 12
    assert sc._frozen_count == 2 and set(sc._frozen["/tracks/0"]) == {a.id, b.id}
    m.remove(a.id)
    m.step_all()
    sc.update(snaps(m))
    assert set(sc.crafts) == {b.id} and sc._batch_ids == (b.id,)
    assert all(a.id not in r for r in sc._frozen.values())            # its track went with it
    b.set_wind(WindScenario())
    m.step_all()
    sc.update(snaps(m))
    assert sc._arrows is None                                          # calm: no arrow


def test_tracks_in_the_scene_are_bounded(scene, monkeypatch):
    """The 3D view keeps the last SCENE_TRACK_S of each track: the points and the frozen nodes
    (which viser keeps for every new client) stop growing, the newest points stay."""
    monkeypatch.setattr(S, "SCENE_TRACK_POINTS", 20)
    m, sc = scene
    a = m.create("alpha", speed_kn=30.0)
    for _ in range(300):
        m.step_all()
        sc.update(snaps(m))
    c = sc.crafts[a.id]
    assert c.end() == 300 and c.n <= 25 and c.base >= 275
    assert len(sc._frozen) <= 20 // 5 + 2 and sc._frozen_count == 60
    last = c.points(c.end() - 1, c.end())[0]
    s = a.snapshot()
    d = float(np.hypot(*last[:2]))
    assert d > 80 and d == pytest.approx(float(np.hypot(s["x"], s["y"])), abs=1.0)    # the newest point kept


def test_busy_viser_port_is_an_error(scene):
    m, sc = scene
    other = S.Scene(m, load_settings({"viser_port": sc.port, "port": free_port()}, env={}))
    with pytest.raises(S.ViserPortBusy, match=str(sc.port)):
        other.start()
