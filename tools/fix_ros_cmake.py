"""Repair the ROS wheels' exported CMake files for this machine.

About twenty ``share/*/cmake/*Export.cmake`` files in the ros-jazzy wheels carry the
include directories of the machine they were built on (``/opt/python/cp311-cp311/...``).
CMake's generate step then fails on the missing paths. Rewrite them to this
interpreter's Python and numpy include directories. Idempotent; exits non-zero if a
foreign path remains afterwards.
"""

from __future__ import annotations

import re
import sys
import sysconfig
from pathlib import Path

import numpy

FOREIGN = re.compile(r"/opt/python/cp\d+-cp\d+")


def main() -> int:
    prefix = Path(sys.prefix)
    py_inc = sysconfig.get_paths()["include"]
    np_inc = numpy.get_include()
    changed = 0
    for f in sorted(prefix.glob("share/*/cmake/*.cmake")):
        text = f.read_text()
        if not FOREIGN.search(text):
            continue
        new = re.sub(r"/opt/python/cp\d+-cp\d+/include/python3\.\d+", py_inc, text)
        new = re.sub(r"/opt/python/cp\d+-cp\d+/lib/python3\.\d+/site-packages/numpy/_core/include", np_inc, new)
        if FOREIGN.search(new):
            print(f"fix_ros_cmake: unknown foreign path left in {f}", file=sys.stderr)
            return 1
        f.write_text(new)
        changed += 1
    for inc in (py_inc, np_inc):
        if not Path(inc).is_dir():
            print(f"fix_ros_cmake: include directory {inc} does not exist", file=sys.stderr)
            return 1
    print(f"fix_ros_cmake: rewrote {changed} CMake file(s) to {py_inc} and {np_inc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
