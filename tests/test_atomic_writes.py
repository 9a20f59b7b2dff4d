"""Atomic writes leave the process umask alone and give files the permissions open() would."""

from __future__ import annotations

import subprocess
import sys

from tests.conftest import REPO

PROBE = """
import os, stat, sys
os.umask(0o027)
calls = []
real = os.umask
os.umask = lambda mask: calls.append(mask) or real(mask)
import generator.io.atomic, generator.cli  # the writers and everything the command line imports
generator.io.atomic.write_text(sys.argv[1], "x")
os.umask = real
print(calls, oct(real(0o027)), oct(stat.S_IMODE(os.stat(sys.argv[1]).st_mode)))
"""


def test_importing_and_writing_leave_the_umask_as_found_and_files_get_its_permissions(tmp_path):
    result = subprocess.run([sys.executable, "-c", PROBE, str(tmp_path / "out.txt")], cwd=REPO, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    # no umask call at all, the mask still 027, and the file 0666 less that mask
    assert result.stdout.split() == ["[]", "0o27", "0o640"]
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]  # no temp file left beside it
