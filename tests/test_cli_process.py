"""The `px4mix` program's own process set-up (px4mix.cli.run), beside what main() does in-process."""

import ctypes
import subprocess
import sys

import pytest


def test_the_program_sets_the_allocator_and_runs_main(tmp_path):
    try:
        ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):
        pytest.skip("not glibc: run() leaves the allocator alone")
    probe = "from px4mix.cli import keep_freed_memory_in_heap as k; print(k())"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "True"  # glibc accepted both mallopt settings (it returns 0 for a value out of range)
    done = subprocess.run([sys.executable, "-m", "px4mix", "inspect", str(tmp_path / "missing.ulg")],
                          capture_output=True, text=True)
    assert done.returncode != 0 and "missing.ulg" in done.stderr and "Traceback" not in done.stderr
