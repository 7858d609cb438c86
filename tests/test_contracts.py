"""One source per contract: the API's requests against the jobs' typed parameters and the
core's choices, so that a field or a default changed in one place cannot drift."""

from __future__ import annotations

import dataclasses
import typing

import pytest
from exampc.backend.schemas.jobs import SimulationRequest, TrainRequest
from exampc.workers.campaign import CampaignParams
from exampc.workers.live import LiveParams
from exampc.workers.training import TrainParams

from exampc.learning import ALGOS, TARGETS
from exampc.scenarios import CAMPAIGN_SIZE, SCENARIOS


def _defaults(params) -> dict:
    return {f.name: f.default for f in dataclasses.fields(params)}


def test_a_train_request_is_a_train_job_s_parameters_with_the_same_defaults():
    job = _defaults(TrainParams)
    request = TrainRequest.model_fields
    assert set(request) == set(job) - {"demo"}  # the demo's label is not the API's
    for name, field in request.items():
        if not field.is_required():
            assert field.default == job[name], name
    body = TrainRequest(dataset_id=1, target="kpi", algo="forest")
    assert TrainParams.from_dict(body.model_dump()) == TrainParams(1, "kpi", "forest")


@pytest.mark.parametrize(
    ("make", "params"),
    [
        (SimulationRequest.campaign_params, CampaignParams),
        (SimulationRequest.live_params, LiveParams),
    ],
)
def test_a_simulation_request_gives_its_job_s_parameters_and_defaults(make, params):
    job = _defaults(params)
    request = SimulationRequest(scenario="racing", duration=5.0, tuning="t", name="n")
    given = make(request)
    assert params.from_dict(given)  # every key is a parameter of the job
    fields = {"count" if name == "n" else name: name for name in job}  # the API says count
    for field, name in fields.items():
        if name in given and name not in {"scenario", "duration", "tuning", "name"}:
            default = SimulationRequest.model_fields[field].default
            assert default == job[name], name  # seed, realtime, n: the job's defaults
    assert SimulationRequest.model_fields["count"].default == CAMPAIGN_SIZE


def test_the_api_s_choices_are_the_core_s():
    fields = {**TrainRequest.model_fields, **SimulationRequest.model_fields}
    assert typing.get_args(fields["algo"].annotation) == ALGOS
    assert typing.get_args(fields["target"].annotation) == TARGETS
    assert typing.get_args(fields["scenario"].annotation) == SCENARIOS


def test_the_command_line_s_campaign_size_is_the_job_s():
    from exampc.cli.simulate import simulate

    option = next(p for p in simulate.commands["avp"].params if p.name == "n")
    assert option.default == CampaignParams.n == CAMPAIGN_SIZE
