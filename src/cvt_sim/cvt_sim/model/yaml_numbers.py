"""YAML as people write numbers in it.

PyYAML reads YAML 1.1, where a float needs a dot: ``1e-12`` and ``5E3`` are
strings there, and a parameter file that says ``sample_interval: 1e-12`` was
refused as "not a number". YAML 1.2's core schema (and ROS 2's own parameter
file parser, which reads plain scalars with ``strtod``) take them as floats.
:func:`load` is ``yaml.safe_load`` with the YAML 1.2 float forms added;
everything else (strings, ints, ``.inf``) reads as before.
"""

from __future__ import annotations

import re
from typing import Any

import yaml

# YAML 1.2 core schema floats without a dot, which YAML 1.1 reads as strings: 1e-12, +2E3, 5.e3 is already 1.1.
_EXPONENT_FLOAT = re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$")


class NumberLoader(yaml.SafeLoader):
    """SafeLoader that also resolves exponent-form numerals as floats."""


NumberLoader.add_implicit_resolver("tag:yaml.org,2002:float", _EXPONENT_FLOAT, list("-+0123456789."))


def load(text: str | bytes) -> Any:
    """The document in ``text``; raises ``yaml.YAMLError`` as ``yaml.safe_load`` does."""
    return yaml.load(text, Loader=NumberLoader)
