"""What the experiment scripts share: the results folder, the ``--out`` option, and the tails
that write a table or a figure (atomically, through `jaxsph.io.atomic_path`, saying where).

The scripts import it as ``_common`` (``python experiments/<name>.py`` puts this folder on
``sys.path``).
"""

from __future__ import annotations

import os

from jaxsph.io import atomic_path, write_rows

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
"""experiments/results: where every script writes by default."""


def add_out(parser, default: str = RESULTS, what: str = "folder for the CSV and PNG files"):
    """The ``--out`` option of a script's parser (``default``: the results folder)."""
    parser.add_argument("--out", default=default, help=what)


def pyplot():
    """`matplotlib.pyplot` on the Agg backend (files only, no display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str, dpi: int = 110) -> str:
    """Write ``fig`` to ``path`` as a PNG, atomically; close it; print and return the path."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    pyplot().close(fig)
    print(f"wrote {path}")
    return path


def save_rows(path: str, rows: list[dict], digits: int = 6) -> str:
    """Write ``rows`` (dicts with the same keys) as a CSV table (`jaxsph.io.write_rows`,
    ``digits`` significant digits); print and return the path."""
    write_rows(path, rows, digits)
    print(f"wrote {path}")
    return path
