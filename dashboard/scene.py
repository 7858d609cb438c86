"""Where a run drives: its reference path or race track and its obstacles, ready to draw.

A run's scenario comes with the run (`scenario`) or in its dataset's metadata
(`meta.scenarios[<run label>]`, as a campaign log carries it). Parking
scenarios give waypoints (m) and obstacles in the path frame (s, w in m, w
moving at vw m/s for a pedestrian); race tracks give the drawing of
`Track.to_meta` (centerline and edges in m).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from exampc.path import Path
from exampc.tracks import lap_lines


@dataclass(frozen=True)
class Scene:
    """path: {"x", "y"} (and track edges); obstacles: {"x", "y", "r"} at one instant (m)."""

    path: dict[str, list[float]] | None
    obstacles: list[dict[str, float]] = field(default_factory=list)


def scenario_of(run: dict, dataset: dict) -> dict:
    """The run's scenario: its own, or the one its dataset's metadata keeps under its label."""
    if run.get("scenario"):
        return run["scenario"]
    meta = dataset.get("meta") or {}
    scenario = dict((meta.get("scenarios") or {}).get(str(run["label"])) or {})
    if "track" in meta and "track" not in scenario:
        scenario["track"] = meta["track"]
    return scenario


def scene_at(scenario: dict, t: float) -> Scene:
    """The path and the obstacles where they are at time t (s) of the run."""
    if scenario.get("track"):
        return Scene(scenario["track"])
    waypoints = scenario.get("waypoints")
    if not waypoints:
        return Scene(None)
    x, y = np.asarray(waypoints, dtype=float).T
    reference = Path.from_points(x, y, spacing=1.0)
    s_samples = np.linspace(0.0, reference.length, max(int(reference.length), 2))
    px, py = reference.position(s_samples)
    obstacles = []
    for ob in scenario.get("obstacles") or ():
        s = ob["s"] + ob.get("vs", 0.0) * t
        w = ob["w"] + ob.get("vw", 0.0) * t
        ox, oy = reference.from_frenet(np.array([s]), np.array([w]))
        radius = max(ob.get("half_width", 0.5), min(ob.get("half_length", 0.5), 1.2))
        obstacles.append({"x": float(ox[0]), "y": float(oy[0]), "r": float(radius)})
    return Scene({"x": px.tolist(), "y": py.tolist()}, obstacles)


def lap_summary(dataset: dict) -> str | None:
    """A racing dataset's laps beside its QSS centerline lap (`exampc.tracks.qss_lap`), as
    `exampc simulate racing` prints them; None when its metadata has no QSS lap.

    The lap times in a dataset's metadata are those of the run that made it, so they
    are shown for a one-run dataset only.
    """
    meta = dataset.get("meta") or {}
    qss = meta.get("qss_lap_time")
    if not qss:
        return None
    laps = meta.get("lap_times") or [] if dataset.get("n_runs", 1) == 1 else []
    if not laps:
        return f"QSS centerline lap {qss:.2f} s"
    return "; ".join(lap_lines(laps, qss, meta.get("qss_start_lap_time")))
