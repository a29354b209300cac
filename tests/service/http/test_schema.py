"""Schemathesis over the live OpenAPI schema of a real `pdimpact serve` (no workers: accepted jobs
stay queued): a bounded number of generated requests per operation (EXAMPLES), valid ones and,
where the schema allows any, invalid ones, must never get a 5xx, and every answer must match what
the schema declares (status code, content type, headers, body), with every check schemathesis has
but one: positive_data_acceptance, because a scene that fits the schema field by field can still
be refused for reasons a JSON schema cannot state (the time step against the stable bound of the
chosen dx, `nose` given twice with different values, the service's limits): those are 422s that
name the field. The unbounded run (`st run ... --checks all`) is a command in docs/service.md.
Failures of all operations are collected and reported together."""
from __future__ import annotations

import pytest
from svc_helpers import LiveServer

schemathesis = pytest.importorskip("schemathesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402  (schemathesis brings hypothesis)
from hypothesis.errors import Unsatisfiable  # noqa: E402
from schemathesis import GenerationMode  # noqa: E402
from schemathesis.checks import CHECKS  # noqa: E402
from schemathesis.specs.openapi.checks import positive_data_acceptance  # noqa: E402

ALL_BUT_ONE = [c for c in CHECKS.get_all() if c is not positive_data_acceptance]

EXAMPLES = 25  # per operation and mode: 14 operations, about a minute in all on 2 cores


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    base = tmp_path_factory.mktemp("schema")
    s = LiveServer(base / "data", 0, base / "server.log",
                   env={"PDIMPACT_WARM": "0", "PDIMPACT_MAX_QUEUED": "5000", "PDIMPACT_MAX_QUEUED_PER_CLIENT": "5000"})
    yield s.start()
    s.stop()
    s.client.close()


@pytest.mark.parametrize("mode", ["positive", "negative"])
def test_no_server_errors_and_answers_match_the_schema(server, mode):
    schema = schemathesis.openapi.from_url(f"{server.url}/openapi.json")
    failures, ran = [], 0
    for result in schema.get_all_operations():
        op = result.ok()

        @given(case=op.as_strategy(generation_mode=GenerationMode(mode)))
        @settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                  suppress_health_check=list(HealthCheck))
        def run(case):
            case.call_and_validate(base_url=server.url, checks=ALL_BUT_ONE, timeout=30)

        try:
            run()
            ran += 1
        except Unsatisfiable:  # negative mode: an unconstrained string path parameter has no invalid value
            continue
        except Exception as e:  # collect every operation's failure, then fail once with all of them
            failures.append(f"{op.method.upper()} {op.path}: {str(e)[:1500]}")
    assert ran >= (10 if mode == "positive" else 2)
    assert not failures, "\n\n".join(failures)
