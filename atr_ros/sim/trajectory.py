"""UAV trajectories: where the camera is, and which way the vehicle is heading, at time t.

Headings are compass bearings in degrees (0 = north = +y, 90 = east = +x), the convention of
`atr_ros.core.camera.CameraPose.looking_down`. Positions are ENU metres; altitude is above the
ground plane. All trajectories are pure functions of t, so any frame can be rendered alone.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def bearing_vector(heading_deg: float) -> np.ndarray:
    """Unit ground vector (x, y) of a compass bearing."""
    h = math.radians(heading_deg)
    return np.array([math.sin(h), math.cos(h)])


def vector_bearing(dx: float, dy: float) -> float:
    """Compass bearing (degrees in [0, 360)) of a ground vector."""
    return math.degrees(math.atan2(dx, dy)) % 360.0


@dataclass(frozen=True)
class Straight:
    """Straight line at constant altitude and speed (the thesis' chapter 5 flight)."""

    start: tuple[float, float]
    heading_deg: float
    speed: float
    altitude: float

    def state(self, t: float, ground_height: float = 0.0) -> tuple[np.ndarray, float]:
        xy = np.asarray(self.start, float) + self.speed * t * bearing_vector(self.heading_deg)
        return np.array([xy[0], xy[1], ground_height + self.altitude]), self.heading_deg


@dataclass(frozen=True)
class Lawnmower:
    """Boustrophedon survey: `legs` parallel legs of `leg_length`, `spacing` apart, joined by
    straight cross-track segments; the pattern repeats back and forth if time runs past it."""

    origin: tuple[float, float]
    heading_deg: float
    leg_length: float
    spacing: float
    legs: int
    speed: float
    altitude: float
    turn: str = "right"   # side of the first leg the second one lies on

    def waypoints(self) -> np.ndarray:
        along = bearing_vector(self.heading_deg)
        side = bearing_vector(self.heading_deg + (90.0 if self.turn == "right" else -90.0))
        pts = []
        p = np.asarray(self.origin, float)
        for k in range(self.legs):
            a = p + k * self.spacing * side
            b = a + self.leg_length * along
            pts.extend([a, b] if k % 2 == 0 else [b, a])
        return np.array(pts)

    def state(self, t: float, ground_height: float = 0.0) -> tuple[np.ndarray, float]:
        pts = self.waypoints()
        seg = np.diff(pts, axis=0)
        lens = np.linalg.norm(seg, axis=1)
        total = float(lens.sum())
        s = self.speed * t
        # Past the end the vehicle flies the pattern backwards, then forwards again.
        if total > 0:
            cycle = s % (2 * total)
            backwards = cycle > total
            s = 2 * total - cycle if backwards else cycle
        else:
            backwards = False
        cum = np.concatenate([[0.0], np.cumsum(lens)])
        i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
        frac = 0.0 if lens[i] == 0 else (s - cum[i]) / lens[i]
        xy = pts[i] + frac * seg[i]
        d = -seg[i] if backwards else seg[i]
        return np.array([xy[0], xy[1], ground_height + self.altitude]), vector_bearing(d[0], d[1])


@dataclass(frozen=True)
class Orbit:
    """Circle around `center` at constant altitude and speed; `start_bearing_deg` is where on
    the circle (seen from the centre) the vehicle starts. With look='center' the camera's
    heading points at the centre, otherwise along the flight direction."""

    center: tuple[float, float]
    radius: float
    altitude: float
    speed: float
    clockwise: bool = False
    start_bearing_deg: float = 180.0
    look: str = "center"

    def state(self, t: float, ground_height: float = 0.0) -> tuple[np.ndarray, float]:
        # Bearings grow clockwise on a compass, so a clockwise orbit adds to the bearing.
        dtheta = math.degrees(self.speed * t / self.radius) * (1.0 if self.clockwise else -1.0)
        b = self.start_bearing_deg + dtheta
        xy = np.asarray(self.center, float) + self.radius * bearing_vector(b)
        if self.look == "center":
            heading = (b + 180.0) % 360.0
        else:
            heading = (b + (90.0 if self.clockwise else -90.0)) % 360.0
        return np.array([xy[0], xy[1], ground_height + self.altitude]), heading

    @property
    def auto_depression_deg(self) -> float:
        """Depression angle that puts the orbit centre on the optical axis."""
        return math.degrees(math.atan2(self.altitude, self.radius))


Trajectory = Straight | Lawnmower | Orbit
