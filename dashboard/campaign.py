"""The overview's campaign form as a request to POST /simulations: plain values in, a dict out.

No Dash here, so the form's rules are unit-tested without a browser. Where a
racing campaign runs: the built-in track of the campaign's seed, the built-in
track of another seed ("builtin:<seed>"), or a track file sent as its text
(`track_csv`); the API checks the file and answers 422 naming its row.
"""

from __future__ import annotations

# the form's track choices
BUILTIN, SEEDED, FILE = "builtin", "seeded", "file"
TRACKS = {
    BUILTIN: "built-in track (the campaign's seed)",
    SEEDED: "built-in track of a seed",
    FILE: "track file (CSV)",
}


class FormError(ValueError):
    """The form cannot make a request; the message says what to fill in."""


def _number(value, name: str, *, positive: bool = False) -> int | float:
    if value is None or value == "":
        raise FormError(f"Fill in the {name}.")
    if positive and value <= 0:
        raise FormError(f"The {name} must be above 0.")
    return value


def campaign_request(
    scenario: str,
    count,
    duration,
    seed,
    tuning: str | None,
    track: str | None = None,
    track_seed=None,
    track_csv: str | None = None,
) -> dict:
    """The request body of a campaign: `count` scenarios of `duration` s from `seed`.

    track (racing only, ignored for avp): BUILTIN, SEEDED (with track_seed) or FILE
    (with track_csv, the file's text). FormError when the form lacks what the choice needs.
    """
    request = {
        "scenario": scenario,
        "count": _number(count, "number of scenarios", positive=True),
        "duration": _number(duration, "duration", positive=True),
        "seed": _number(seed, "seed"),
    }
    if tuning and tuning.strip():
        request["tuning"] = tuning.strip()
    if scenario != "racing" or track in (None, BUILTIN):
        return request
    if track == SEEDED:
        return {**request, "track": f"builtin:{int(_number(track_seed, 'track seed'))}"}
    if track == FILE:
        if not track_csv or not track_csv.strip():
            raise FormError("Drop a track file or paste its rows (x_m, y_m, w_tr_right_m, ...).")
        return {**request, "track_csv": track_csv}
    raise FormError(f"Unknown track choice {track!r}.")


def track_text(content: bytes, filename: str) -> str:
    """A dropped track file's text; FormError when it is not text."""
    try:
        return content.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise FormError(f"{filename} is not a text (CSV) file.") from None


def live_request(scenario: str, duration, seed, tuning: str | None) -> dict:
    """The request body of a live simulation: one scenario of `seed` (on its built-in track
    for racing), paced to the wall clock, its instances stored as it runs."""
    request = campaign_request(scenario, 1, duration, seed, tuning)
    return {**request, "live": True, "realtime": True}
