"""Lookahead of the live monitor: the features the NMPC would see along a predicted plan.

The API gives the approximate NMPC's plan decoded at chosen times; a feature
tied to a planned variable moves with it, feature(t) = feature(0) + gain *
(x(t) - x(0)), and scenario parameters are held. The monitor's forecast of
those features is the KPI forecast of the coming seconds.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from exampc.logformat import STATE_FEATURES

AHEAD_S = (0.5, 1.0, 1.5, 2.0, 3.0)  # lookahead times shown on the live monitor


def lookahead_instances(
    features: Mapping[str, float],
    trajectories: Mapping[str, Sequence[float]],
    times: Sequence[float],
    feature_map: Mapping[str, tuple[str, float]] = STATE_FEATURES,
) -> list[dict[str, float]]:
    """Feature vectors at each of times[1:] (s ahead; times[0] must be 0, the plan's start).

    trajectories: variable -> plan values at `times`, as the predictions endpoint decodes them.
    """
    if not times or times[0] != 0.0:
        raise ValueError("the plan must be decoded at 0 s first, then at the times ahead")
    out = []
    for k in range(1, len(times)):
        row = dict(features)
        for feature, (variable, gain) in feature_map.items():
            if feature in row and variable in trajectories:
                plan = trajectories[variable]
                row[feature] = row[feature] + gain * (plan[k] - plan[0])
        out.append(row)
    return out
