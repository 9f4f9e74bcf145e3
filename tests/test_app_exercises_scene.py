"""The exercises' scenery in the 3D view (app/training/scene_exercises.py), against a stand-in
for viser's scene API (no server, no browser): which nodes are made, where the ship is, and that
the ship's mesh leaves the well deck open."""
from __future__ import annotations

import math

import numpy as np
import pytest

from app.training.exercises.service import _Run, load_library
from app.training.scene_exercises import SceneryLayer, ship_mesh
from sim.units import KNOT


class Node:
    def __init__(self, scene, name, kw):
        self.scene, self.name, self.kw = scene, name, kw
        self.position = kw.get("position")

    def remove(self):
        self.scene.nodes.pop(self.name, None)


class FakeScene:
    def __init__(self):
        self.nodes: dict[str, Node] = {}

    def __getattr__(self, attr):
        if not attr.startswith("add_"):
            raise AttributeError(attr)

        def add(name, *args, **kw):
            n = Node(self, name, {**kw, "args": args})
            self.nodes[name] = n
            return n
        return add


class Service:
    def __init__(self, runs):
        self.runs = runs


def test_lane_gates_and_the_moving_ship():
    lib = load_library()
    lane, wd = _Run(lib["lane"], 0), _Run(lib["welldeck"], 0)
    wd.t0, wd.last_t = 10.0, 110.0                         # 100 s into the exercise
    scene = FakeScene()
    layer = SceneryLayer(scene)
    layer.update(Service({"a": lane, "b": wd, "c": _Run(lib["lane"], 0)}))
    names = set(scene.nodes)
    assert {f"/exercise/lane/g{k}/posts" for k in range(1, 6)} <= names and "/exercise/lane/lane/0" in names
    assert "/exercise/welldeck" not in names and "/ship/b" in names and "/ship/a" not in names
    posts = scene.nodes["/exercise/lane/g1/posts"].kw["args"][0]
    assert posts[0][0].tolist() == [-75.0, 400.0, 0.0]        # scene X east, Y north: post a at (400 N, -75 E)
    ship = lib["welldeck"].scenery.ship
    x = ship.start[0] + 100 * ship.speed_kn * KNOT          # steaming north at 5 kn for 100 s
    assert scene.nodes["/ship/b"].position[1] == pytest.approx(x, abs=0.01)
    wd.last_t = 130.0
    layer.update(Service({"b": wd}))
    assert scene.nodes["/ship/b"].position[1] == pytest.approx(x + 20 * ship.speed_kn * KNOT, abs=0.01)
    assert not any(n.startswith("/exercise/lane") for n in scene.nodes)   # nobody runs lane any more


def test_ship_mesh_leaves_the_well_deck_open():
    ship = load_library()["welldeck"].scenery.ship
    v, f = ship_mesh(ship.length_m, ship.beam_m, ship.well_deck)
    tri = v[f]                                               # (M, 3, 3) body axes: x forward, y port
    centroid = tri.mean(axis=1)
    L2, w, d = ship.length_m / 2, ship.well_deck.width_m / 2, ship.well_deck.length_m
    inside = (centroid[:, 0] > -L2 + 0.5) & (centroid[:, 0] < -L2 + d - 0.5) & (np.abs(centroid[:, 1]) < w - 0.5)
    assert not inside.any()
    assert v[:, 0].min() == pytest.approx(-L2) and v[:, 0].max() == pytest.approx(L2)
    assert v[:, 1].max() == pytest.approx(ship.beam_m / 2) and math.isclose(float(v[:, 2].min()), 0.0)
