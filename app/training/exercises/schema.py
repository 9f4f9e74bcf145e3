"""The exercise definition: a strict pydantic schema (docs/exercises.md describes the JSON format).

Positions are ``[x_m, y_m]``: metres north and east of the origin, the frame of the session state.
Headings and directions in degrees from north, clockwise; speeds in knots (these are the edge units,
named in the field names); times in seconds of exercise time (from the start or the last reset; a
paused session's clock stands still).  Unknown fields are refused, JSON types are strict: a bad
definition is a 422 that names the field.
"""
from __future__ import annotations

import math
from typing import Annotated, Literal, Union

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator

from ...core.names import Name

MAX_M = 100_000.0           # every position at most 100 km from the origin (as a session's start)

Coord = Annotated[float, Field(ge=-MAX_M, le=MAX_M, allow_inf_nan=False)]
Point = Annotated[list[Coord], Field(min_length=2, max_length=2,
                                     description="[x_m, y_m]: metres north and east of the origin")]
Deg360 = Annotated[float, Field(ge=0.0, le=360.0, allow_inf_nan=False)]
Knots = Annotated[float, Field(ge=0.0, le=60.0, allow_inf_nan=False)]
# Lower bounds (issue 22): a heading held within 1e-12 deg for 1e-12 s "passed" at once.  The
# evaluator samples every 0.1 s, the pages show a heading to 1 deg and a speed to 0.1 kn.
MIN_S = 1.0                 # any time of an exercise: at least 1 s (10 of the evaluator's samples)
MIN_TOL_DEG = 1.0           # a heading tolerance: at least 1 deg (the heading's display resolution)
MIN_STOP_KN = 0.5           # "stopped": under at least 0.5 kn (a craft on its cushion never holds 0)
MIN_CLOSING_KN = 0.5        # a well deck's closing-speed limit: at least 0.5 kn
Seconds = Annotated[float, Field(ge=MIN_S, le=86400.0, allow_inf_nan=False)]
TolDeg = Annotated[float, Field(ge=MIN_TOL_DEG, le=90.0, allow_inf_nan=False)]
Weight = Annotated[float, Field(ge=0.0, le=100.0, allow_inf_nan=False)]
IdStr = Annotated[str, Field(min_length=1, max_length=40, pattern=r"^[a-z0-9][a-z0-9_-]*$")]
Text = Name(80)             # a name or label: app/core/names.py (no control, bidi or zero-width characters)


def _integral(v):
    return int(v) if isinstance(v, float) and v.is_integer() and abs(v) < 2 ** 63 else v


class _Def(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class Start(_Def):
    x_m: Coord = Field(0.0, description="north of the origin [m]")
    y_m: Coord = Field(0.0, description="east of the origin [m]")
    heading_deg: Deg360 = Field(0.0, description="heading [deg from north, clockwise]")
    speed_kn: Knots = Field(0.0, description="speed ahead [kn]")


class WindEventDef(_Def):
    """sim.wind.WindEvent: from t_s on the mean wind steps (or ramps over ramp_s) to a new value."""
    t_s: float = Field(ge=0.0, le=86400.0, allow_inf_nan=False, description="exercise time of the event [s]")
    speed_mps: float = Field(ge=0.0, le=40.0, allow_inf_nan=False)
    from_deg: Deg360
    kind: Literal["step", "ramp"] = "step"
    ramp_s: float = Field(0.0, ge=0.0, le=3600.0, allow_inf_nan=False)
    gust_speed_mps: float | None = Field(None, ge=0.0, le=20.0, allow_inf_nan=False)
    gust_dir_deg: float | None = Field(None, ge=0.0, le=90.0, allow_inf_nan=False)


class WindDef(_Def):
    """sim.wind.WindScenario.to_dict() / from_dict(): the mean wind, its gusts, its timed events."""
    speed_mps: float = Field(0.0, ge=0.0, le=40.0, allow_inf_nan=False, description="mean wind speed [m/s]")
    from_deg: Deg360 = Field(0.0, description="where it blows from [deg from north]")
    gust_speed_mps: float = Field(0.0, ge=0.0, le=20.0, allow_inf_nan=False)
    gust_dir_deg: float = Field(0.0, ge=0.0, le=90.0, allow_inf_nan=False)
    gust_tau_s: float = Field(5.0, gt=0.0, le=600.0, allow_inf_nan=False)
    seed: Annotated[int, BeforeValidator(_integral)] = Field(0, ge=0, le=2 ** 31 - 1)
    events: list[WindEventDef] = Field(default_factory=list, max_length=100)


class Lane(_Def):
    """A boat lane drawn as a corridor along a polyline."""
    centerline: list[Point] = Field(min_length=2, max_length=100)
    width_m: float = Field(gt=0.0, le=5000.0, allow_inf_nan=False)


class Beach(_Def):
    """The water's edge, a polyline; the land is on the side given (as seen walking from the first point)."""
    line: list[Point] = Field(min_length=2, max_length=100)
    land: Literal["left", "right"] = Field("right", description="the side of the line the land is on, "
                                           "walking from its first point to its last")


class WellDeck(_Def):
    width_m: float = Field(gt=0.0, le=60.0, allow_inf_nan=False, description="clear width between the walls [m]")
    length_m: float = Field(gt=0.0, le=400.0, allow_inf_nan=False, description="from the stern gate forward [m]")


class Ship(_Def):
    """A ship on a straight course at a steady speed, with a well deck open at the stern."""
    name: Text = "ship"
    start: Point = Field(description="the ship's centre at exercise time 0")
    heading_deg: Deg360
    speed_kn: float = Field(ge=0.0, le=30.0, allow_inf_nan=False)
    length_m: float = Field(gt=0.0, le=400.0, allow_inf_nan=False)
    beam_m: float = Field(gt=0.0, le=80.0, allow_inf_nan=False)
    well_deck: WellDeck | None = None

    @model_validator(mode="after")
    def _fits(self):
        wd = self.well_deck
        if wd is not None and (wd.width_m >= self.beam_m or wd.length_m >= self.length_m):
            raise ValueError("ship.well_deck must be narrower than beam_m and shorter than length_m")
        return self


class Marker(_Def):
    name: Text
    at: Point


class Scenery(_Def):
    lane: Lane | None = None
    beach: Beach | None = None
    ship: Ship | None = None
    markers: list[Marker] = Field(default_factory=list, max_length=100)


# -- objectives -------------------------------------------------------------------------------
class _Objective(_Def):
    id: IdStr
    label: Text | None = Field(None, description="what the trainee sees (default: from the type)")
    weight: Weight = Field(1.0, description="its share of the total (docs/exercises.md, rubric)")
    within_s: Seconds | None = Field(None, description="time allowed from when it becomes the current "
                                     "objective (default: until the exercise's time limit)")


class GateObjective(_Objective):
    type: Literal["gate"]
    a: Point = Field(description="one post")
    b: Point = Field(description="the other post")
    min_kn: Knots | None = Field(None, description="passing slower fails")
    max_kn: Knots | None = Field(None, description="passing faster fails")

    @model_validator(mode="after")
    def _wide(self):
        if math.dist(self.a, self.b) < 1.0:
            raise ValueError("a gate's posts a and b must be at least 1 m apart")
        return self


class SpeedObjective(_Objective):
    type: Literal["speed"]
    min_kn: Knots = Field(description="reach this speed over the ground")


class HeadingHoldObjective(_Objective):
    type: Literal["heading_hold"]
    heading_deg: Deg360
    tol_deg: TolDeg
    hold_s: Seconds
    min_kn: Knots | None = Field(None, description="the hold counts only at this speed or more")


class StopObjective(_Objective):
    type: Literal["stop_in_box"]
    center: Point
    heading_deg: Deg360 = Field(description="the box's long axis, the direction of approach")
    length_m: float = Field(gt=0.0, le=10000.0, allow_inf_nan=False, description="along the axis")
    width_m: float = Field(gt=0.0, le=10000.0, allow_inf_nan=False, description="across the axis")
    stop_kn: float = Field(2.0, ge=MIN_STOP_KN, le=10.0, allow_inf_nan=False, description="stopped: under this speed")


class BeachObjective(_Objective):
    type: Literal["beach_landing"]
    a: Point = Field(description="one end of the landing zone on the water's edge")
    b: Point = Field(description="the other end")
    heading_deg: Deg360 = Field(description="the heading to land on")
    tol_deg: TolDeg
    max_kn: Knots = Field(description="land slower than this")

    @model_validator(mode="after")
    def _wide(self):
        if math.dist(self.a, self.b) < 1.0:
            raise ValueError("a landing zone's ends a and b must be at least 1 m apart")
        return self


class WellDeckObjective(_Objective):
    type: Literal["well_deck"]
    max_closing_kn: float = Field(ge=MIN_CLOSING_KN, le=30.0, allow_inf_nan=False,
                                  description="speed relative to the ship when crossing the stern gate")


Objective = Annotated[Union[GateObjective, SpeedObjective, HeadingHoldObjective, StopObjective,
                            BeachObjective, WellDeckObjective], Field(discriminator="type")]


class Exercise(_Def):
    id: IdStr
    name: Text
    briefing: str = Field(min_length=1, max_length=4000)
    model_id: str | None = Field(None, min_length=1, max_length=64,
                                 description="a stored model (GET /api/models); default model if omitted")
    start: Start
    wind: WindDef = Field(default_factory=WindDef)
    time_limit_s: Seconds = Field(description="the exercise ends then, whatever is still pending fails")
    scenery: Scenery = Field(default_factory=Scenery)
    objectives: list[Objective] = Field(min_length=1, max_length=50)

    @model_validator(mode="after")
    def _consistent(self):
        ids = [o.id for o in self.objectives]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ValueError(f"objective ids must be unique: {', '.join(dup)} repeated")
        for i, o in enumerate(self.objectives):
            if o.type == "well_deck" and (self.scenery.ship is None or self.scenery.ship.well_deck is None):
                raise ValueError(f"objectives.{i} ({o.id}): a well_deck objective needs scenery.ship with a well_deck")
        return self
