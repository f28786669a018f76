"""Load an experiment script (`experiments/<name>.py`) as a module, for the tests that use it."""

import importlib.util
import os
import sys

EXPERIMENTS = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "experiments"))


def load_experiment(name):
    # The scripts import their shared plumbing (`_common`) from their own folder, which
    # `python experiments/<name>.py` puts on sys.path.
    if EXPERIMENTS not in sys.path:
        sys.path.insert(0, EXPERIMENTS)
    path = os.path.join(EXPERIMENTS, f"{name}.py")
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
