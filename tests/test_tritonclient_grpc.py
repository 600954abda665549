"""The suites that drive the server with tritonclient.grpc, each in a pytest process of its own.

See ``TRITON_GRPC_SUITES`` in conftest.py for why they cannot share this process.
"""

import importlib.util
import os
import subprocess
import sys

import pytest

from tests.conftest import TRITON_GRPC_PROCESS, TRITON_GRPC_SUITES
from tests.helpers import REPO

# looked up, not imported: importing it here would put its descriptors into this process
if importlib.util.find_spec("tritonclient") is None:
    pytest.skip("tritonclient is not installed", allow_module_level=True)


@pytest.mark.parametrize("suite", TRITON_GRPC_SUITES)
def test_suite_passes_in_its_own_process(suite):
    env = {**os.environ, TRITON_GRPC_PROCESS: "1"}
    out = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", f"tests/{suite}"],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=300,
    )
    assert out.returncode == 0, out.stdout[-6000:] + out.stderr[-2000:]
    assert " passed" in out.stdout.splitlines()[-1]
