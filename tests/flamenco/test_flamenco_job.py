"""The Flamenco job type (scripts/flamenco/orthoface_takes.js): its Node test of ``compileJob`` run from pytest."""

import shutil
import subprocess
from pathlib import Path

import pytest

TEST = Path(__file__).with_name("compile_job.test.js")


def test_compile_job_against_a_stand_in_author_api():
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed: the Flamenco job type's test needs Node.js")
    done = subprocess.run([node, str(TEST)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "7 passed" in done.stdout
