"""Point the ROS 2 wheels' rosidl Python cmake exports at this venv.

The PyPI wheels were built in a manylinux container and their
``share/*/cmake/*__rosidl_generator_pyExport.cmake`` files name that
machine's Python and numpy include directories. CMake refuses targets whose
include directories do not exist, so any package that builds interfaces
against them fails. Rewrite those two paths to this interpreter's own.
"""

from __future__ import annotations

import glob
import os
import re
import sys
import sysconfig

import numpy


def main(prefix: str) -> int:
    py_inc = sysconfig.get_paths()["include"]
    np_inc = numpy.get_include()
    pattern = os.path.join(prefix, "share", "*", "cmake", "*__rosidl_generator_pyExport.cmake")
    # Any foreign python include dir and any foreign numpy core include dir.
    py_re = re.compile(r"/opt/python/[^;\"]*/include/python3\.\d+")
    np_re = re.compile(r"/opt/python/[^;\"]*/site-packages/numpy/(?:_core|core)/include")
    changed = 0
    for path in glob.glob(pattern):
        with open(path, encoding="utf-8") as f:
            text = f.read()
        new = np_re.sub(np_inc, text)
        new = py_re.sub(py_inc, new)
        if new != text:
            with open(path, "w", encoding="utf-8") as f:
                f.write(new)
            changed += 1
    print(f"rewrote {changed} cmake export files to {py_inc} and {np_inc}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else sys.prefix))
