"""`hcbench serve` computes the demo study's results as it starts (HCBENCH_WARM_RESULTS_VIEWS),
so the experimenter who opens the page after a restart gets them without waiting (that the
page is then served from what the warm-up computed: tests/app/services/test_results_warm_up.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests import factories
from tests.support.server import (
    REQUEST_TIMEOUT_S,
    create_token_in_process,
    running_server,
    server_client,
    server_env,
    set_up_like_hcbench_setup,
)
from tests.support.waiting import wait_until

pytestmark = pytest.mark.slow

WARM_UP_TIMEOUT_S = 180.0
"""The warm-up imports the statistics stack and computes 20 participants' statistics: seconds
of CPU, far more on a 2-core machine running the suite."""
WARMED = "results computed for demo"


def test_the_server_computes_the_results_as_it_starts(tmp_path: Path) -> None:
    env = server_env(tmp_path, HCBENCH_WARM_RESULTS_VIEWS="4")
    username, _ = set_up_like_hcbench_setup(env)
    token = create_token_in_process(env, username, "warm-up")
    with (
        running_server(env, tmp_path) as server,
        server_client(
            server.base_url, headers=factories.bearer(token), timeout=REQUEST_TIMEOUT_S
        ) as api,
    ):
        wait_until(lambda: WARMED in server.log(), timeout_s=WARM_UP_TIMEOUT_S)
        view = api.get("/api/studies/demo/results")
        assert view.status_code == 200, view.text
        body = view.json()
        assert body["stale"] is False and body["n"]["participants"] == 20
        assert {"factor_means", "metric_means", "correlations_pearson"} <= set(body["figures"])
