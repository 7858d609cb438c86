"""The dashboard's parts that are not figures: the API client's errors, the scene of a
parking run, and the command line. No browser here."""

import socket

import numpy as np
import pytest
from click.testing import CliRunner
from exampc.cli import main
from exampc.dashboard.client import ApiClient, ApiUnavailable
from exampc.dashboard.scene import lap_summary, scenario_of, scene_at


def test_an_api_that_does_not_answer_is_an_error_naming_it():
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]  # free, and nothing listens once closed
    client = ApiClient(f"http://127.0.0.1:{port}/api/v1", timeout=2.0)
    with pytest.raises(ApiUnavailable, match=f"127.0.0.1:{port}/api/v1 does not answer"):
        client.datasets()


def test_client_pages_through_the_real_api_and_carries_its_messages(tmp_path):
    from exampc.backend.app import create_app
    from exampc.config import Settings
    from exampc.dashboard.client import ApiError
    from fastapi.testclient import TestClient
    from fixtures_learning import synthetic_log

    log_file = tmp_path / "synthetic.parquet"  # the learning tests' SYNTHETIC log
    synthetic_log(n_runs=3, steps=30).write_parquet(log_file)
    bad = b"run,t,input_vx,kpi_cost,kpi_solve_time\n0,0.0,1.0,2.0,0.01\n0,0.1,fast,2.1,0.01\n"
    app = create_app(Settings(data_dir=tmp_path, api_token="t0ken"))
    with TestClient(app, base_url="http://testserver/api/v1") as http:
        client = ApiClient("http://testserver/api/v1", token="t0ken", http=http)
        with pytest.raises(ApiError, match="row 2, column 'input_vx'") as refused:
            client.upload("bad.csv", bad)
        assert refused.value.status == 422
        dataset = client.upload(log_file.name, log_file.read_bytes(), {"name": "synthetic"})
        assert [d["id"] for d in client.datasets()] == [dataset["id"]]
        run = client.runs(dataset["id"])[1]
        every = client.instances(dataset["id"], run["id"])
        assert len(every) == 30 and [i["step"] for i in every] == list(range(30))
        assert len(client.instances(dataset["id"], run["id"], limit=7)) == 7
        t = every[9]["t"]
        since = client.instances(dataset["id"], run["id"], t_after=t, t_before=every[20]["t"])
        assert [i["step"] for i in since] == list(range(10, 20))  # "what is new since t"
        assert client.instance_at(dataset["id"], run["id"], 4)["coefs"]
        assert client.instance_at(dataset["id"], run["id"], 30) is None
        with pytest.raises(ApiError, match="does not exist") as missing:
            client.model(999)
        assert missing.value.status == 404
        anonymous = ApiClient("http://testserver/api/v1", http=http)
        with pytest.raises(ApiError, match="bearer token") as unauthorized:
            anonymous.start_simulation({"scenario": "avp"})
        assert unauthorized.value.status == 401


def test_scene_of_a_parking_run_puts_its_obstacles_beside_the_path():
    from exampc.scenarios.avp import make_scenario

    scenario = next(
        s for s in (make_scenario(i, i) for i in range(50)) if any(o.vw for o in s.obstacles)
    )
    dataset = {"meta": {"scenarios": {"7": scenario.to_dict()}}}
    found = scenario_of({"label": "7", "scenario": None}, dataset)
    assert found["waypoints"] == scenario.to_dict()["waypoints"]
    start, later = scene_at(found, 0.0), scene_at(found, 2.0)
    path = scenario.path
    for ob, drawn in zip(scenario.obstacles, start.obstacles, strict=True):
        x, y = path.from_frenet(np.array([ob.s]), np.array([ob.w]))
        assert (drawn["x"], drawn["y"]) == pytest.approx((x[0], y[0]))
    moved = [
        np.hypot(a["x"] - b["x"], a["y"] - b["y"])
        for a, b in zip(start.obstacles, later.obstacles, strict=True)
    ]
    speeds = [np.hypot(o.vs, o.vw) for o in scenario.obstacles]
    np.testing.assert_allclose(moved, 2.0 * np.array(speeds), rtol=0.05, atol=1e-9)
    assert scene_at({}, 0.0).path is None  # an uploaded log without scenario: nothing to draw


def test_dashboard_command_reads_its_token_file(tmp_path):
    result = CliRunner().invoke(main, ["dashboard", "--help"])
    assert result.exit_code == 0
    for option in ("--port", "--host", "--api-url", "--token-file"):
        assert option in result.output
    empty = tmp_path / "token"
    empty.write_text("\n")
    result = CliRunner().invoke(main, ["dashboard", "--token-file", str(empty)])
    assert result.exit_code != 0 and "is empty" in result.output


def test_scene_of_a_racing_run_is_its_track_with_both_edges():
    from exampc.dashboard.figures import vehicle_on_path

    from exampc.tracks import builtin_track

    drawing = builtin_track(0).to_meta()  # what a racing log carries in its metadata
    scene = scene_at(
        scenario_of({"label": "0", "scenario": None}, {"meta": {"track": drawing}}), 3.0
    )
    assert scene.path["left_x"] == drawing["left_x"] and scene.obstacles == []
    fig = vehicle_on_path(scene.path, (drawing["x"][5], drawing["y"][5], 0.0))
    assert [tr.name for tr in fig.data].count("track edge") == 2


def test_a_racing_dataset_shows_its_lap_against_the_qss_lap():
    one_run = {"n_runs": 1, "meta": {"lap_times": [95.2, 94.0], "qss_lap_time": 96.5}}
    assert lap_summary(one_run) == (
        "lap 1: 95.20 s (QSS centerline 96.50 s, 0.99x); "
        "lap 2: 94.00 s (QSS centerline 96.50 s, 0.97x)"
    )
    # A campaign's metadata has the laps of its first run only: the yardstick alone.
    assert lap_summary({**one_run, "n_runs": 3}) == "QSS centerline lap 96.50 s"
    assert lap_summary({"n_runs": 1, "meta": {"kind": "avp"}}) is None
    # The first lap, from the run's rolling start, also against the QSS lap from there.
    started = {"n_runs": 1, "meta": {**one_run["meta"], "qss_start_lap_time": 98.0}}
    assert lap_summary(started) == (
        "lap 1: 95.20 s (QSS centerline 96.50 s, 0.99x; from the start 98.00 s, 0.97x); "
        "lap 2: 94.00 s (QSS centerline 96.50 s, 0.97x)"
    )


def test_campaign_form_asks_for_the_track_a_racing_campaign_runs_on():
    from exampc.dashboard.campaign import FILE, SEEDED, FormError, campaign_request, track_text

    base = ("racing", 2, 30.0, 5, "")
    assert campaign_request(*base) == {
        "scenario": "racing",
        "count": 2,
        "duration": 30.0,
        "seed": 5,
    }
    assert campaign_request(*base, track="builtin") == campaign_request(*base)
    assert campaign_request(*base, track=SEEDED, track_seed=7)["track"] == "builtin:7"
    csv_text = "# x_m,y_m,w_tr_right_m,w_tr_left_m\n0,0,5,5\n"
    sent = campaign_request(*base, track=FILE, track_csv=csv_text)
    assert sent["track_csv"] == csv_text and "track" not in sent
    # a parking campaign takes no track, whatever the hidden racing fields hold
    parking = campaign_request("avp", 4, 20, 0, " baseline ", track=FILE, track_csv=csv_text)
    assert parking == {
        "scenario": "avp",
        "count": 4,
        "duration": 20,
        "seed": 0,
        "tuning": "baseline",
    }
    with pytest.raises(FormError, match="Drop a track file or paste"):
        campaign_request(*base, track=FILE, track_csv="  \n")
    with pytest.raises(FormError, match="track seed"):
        campaign_request(*base, track=SEEDED, track_seed=None)
    with pytest.raises(FormError, match="number of scenarios must be above 0"):
        campaign_request("racing", 0, 30.0, 5, "")
    assert track_text("\ufeff# x_m\n".encode(), "t.csv") == "# x_m\n"  # a BOM is not a cell
    with pytest.raises(FormError, match=r"t\.csv is not a text"):
        track_text(b"\xff\xfe\x00\x81", "t.csv")


def test_campaign_form_requests_are_what_the_api_takes(tmp_path):
    """The form's requests against the real API: queued with their track, or a 422 naming
    the track file's row (the message the overview shows)."""
    from exampc.backend.app import create_app
    from exampc.config import Settings
    from exampc.dashboard.campaign import FILE, SEEDED, campaign_request
    from exampc.dashboard.client import ApiError
    from fastapi.testclient import TestClient

    from exampc.tracks import builtin_track

    app = create_app(Settings(data_dir=tmp_path, api_token="t0ken"))
    with TestClient(app, base_url="http://testserver/api/v1") as http:
        client = ApiClient("http://testserver/api/v1", token="t0ken", http=http)
        seeded = client.start_simulation(campaign_request("racing", 1, 5, 0, "", SEEDED, 3))
        assert seeded["params"]["track"] == "builtin:3"
        good = builtin_track(1).to_csv()
        filed = client.start_simulation(campaign_request("racing", 1, 5, 0, "", FILE, None, good))
        assert filed["params"]["track_csv"] == good and filed["status"] == "queued"
        bad = "# x_m,y_m,w_tr_right_m,w_tr_left_m\n0,0,5,5\n10,0,5,five\n"
        with pytest.raises(ApiError, match="row 3, column w_tr_left_m") as refused:
            client.start_simulation(campaign_request("racing", 1, 5, 0, "", FILE, None, bad))
        assert refused.value.status == 422


def test_a_dropped_file_is_read_from_its_data_url():
    from exampc.dashboard.components import uploaded_bytes

    assert uploaded_bytes("data:text/csv;base64,eCx5Cg==") == b"x,y\n"
    for unreadable in (None, "no comma", "data:text/csv;base64,***"):
        with pytest.raises(ValueError, match="could not read"):
            uploaded_bytes(unreadable)
