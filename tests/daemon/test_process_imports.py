"""What each of the daemon's processes imports (#18 item 10, the boat's memory).

numba costs about 120 MB of resident memory in every process that imports it, the links'
libraries (pymavlink, zenoh, foxglove, mcap) about 60 MB: ``usv daemon`` and its learner
worker load no numba, and the spawned workers (which import their target's module and the
``usv`` script, ``tools.cli``) none of the links either; only the planner worker's job
imports ``algorithms.planner``. ``benchmarks/memory.py`` measures the result.
"""

from __future__ import annotations

import subprocess
import sys

PROBE = """
import sys
from tools.cli import build_parser
{imports}
print(" ".join(sorted(m for m in {watched} if m in sys.modules)))
"""
LINKS = ("pymavlink", "zenoh", "foxglove", "mcap")


def _loaded(imports: str, watched: tuple[str, ...]) -> list[str]:
    code = PROBE.format(imports=imports, watched=watched)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    return out.stdout.split()


def test_usv_daemon_loads_no_numba() -> None:
    assert _loaded('build_parser("daemon")\nimport daemon.app',
                   ("numba", "matplotlib", "sim")) == []


def test_the_workers_load_neither_numba_nor_the_links() -> None:
    assert _loaded("import daemon.planner_service, daemon.learner_service",
                   ("numba", *LINKS)) == []
    assert _loaded("import algorithms.planner", ("numba",)) == ["numba"]  # the probe sees it
