"""Batch-RL algorithms, one module each, mapping to its paper's pseudo-code.

Importing the package imports every module in it, in the order of their names, and each registers
its algorithms (``bail.algos.registry``); ``bail train --help`` lists them in that order. A new
built-in algorithm is one more module here.
"""

import importlib
import pkgutil

for _module in sorted(m.name for m in pkgutil.iter_modules(__path__) if m.name != "registry"):
    importlib.import_module(f"{__name__}.{_module}")
