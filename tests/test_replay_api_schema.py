"""The replay daemon's API against its own OpenAPI schema, with schemathesis: requests generated
from the schema (valid ones and invalid ones) sent to the real uvicorn server on 127.0.0.1; every
response must be no 5xx and conform to the schema (a documented status code, content type and
body). schemathesis's checks run as its ``call_and_validate`` runs them.

Bounded: a few examples per operation and mode (the run stays well under a minute). ``/events``
(an endless stream) is left to the SSE tests; valid ``POST /jobs`` bodies are not sent here (each
starts a real render process; the job tests cover them), invalid ones are.

schemathesis's pytest plugin (``from_fixture``) does not work with this pytest (it reads a node
attribute pytest 9 removed), so the operations are walked with its Python API and hypothesis.
"""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.specs.openapi.checks import positive_data_acceptance
from test_replay_api_helpers import daemon_server, render

MAX_EXAMPLES = 10
#: schema-valid requests the daemon refuses with a documented 400 on grounds a JSON schema cannot
#: state (an upload that is not a hilnav recording, a pty target that is not an absolute path, a
#: line load above 80 %): schemathesis's "valid data must be accepted" check does not apply; every
#: other check does (no 5xx, documented status codes, content types and bodies, invalid data refused)
EXCLUDED = [positive_data_acceptance]


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory):
    tmp = tmp_path_factory.mktemp("schema")
    rec = render("static", tmp / "static.mcap", 2.0)
    with daemon_server(tmp / "data", upload_limit=1 << 20) as (d, url):
        (d.recordings / "a.mcap").write_bytes(rec.read_bytes())
        yield d, url, schemathesis.openapi.from_url(f"{url}/openapi.json")


def _walk(url: str, schema, mode: GenerationMode) -> tuple[int, list[str], list[str]]:
    """Run each operation's examples; (operations run, failures, operations with nothing to
    generate in this mode: no parameter or body that could be made invalid)."""
    failures: list[str] = []
    nothing: list[str] = []
    n_ops = 0
    for result in schema.get_all_operations():
        op = result.ok()
        if op.path == "/events" or (op.method.upper() == "POST" and op.path == "/jobs"
                                    and mode is GenerationMode.POSITIVE):
            continue
        n_ops += 1

        @given(case=op.as_strategy(generation_mode=mode))
        @settings(max_examples=MAX_EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck),
                  database=None, derandomize=True)
        def run(case) -> None:
            response = case.call_and_validate(base_url=url, timeout=30, excluded_checks=EXCLUDED)
            assert response.status_code < 500, response.text

        try:
            run()
        except Unsatisfiable:
            nothing.append(f"{op.method.upper()} {op.path}")
        except (Exception, BaseExceptionGroup) as exc:  # check failures, with the request to reproduce
            failures.append(f"{op.method.upper()} {op.path} [{mode.value}]: {exc}")
    return n_ops, failures, nothing


@pytest.mark.slow
@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE], ids=str)
def test_every_operation_answers_within_its_schema(served, mode: GenerationMode) -> None:
    d, url, schema = served
    n_ops, failures, nothing = _walk(url, schema, mode)
    assert n_ops >= 20
    assert not failures, "\n\n".join(failures)
    if mode is GenerationMode.POSITIVE:
        assert nothing == []
    else:  # only operations whose inputs are all free strings in the path, or none at all
        free = {"GET /health", "GET /metrics", "GET /recordings", "GET /sessions", "GET /jobs"}
        assert all(x in free or (x.split()[1].count("{") == 1 and "name" not in x) for x in nothing), nothing
        assert len(nothing) < n_ops - 5  # the rest were sent invalid requests
    # the recording it could have deleted or overwritten (valid names are generated) is intact
    assert (d.recordings / "a.mcap").is_file()
