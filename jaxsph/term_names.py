"""The names of the term families' options, without their code: what a `Model` checks its
choices against.

The registries of `jaxsph.terms` hold the entries (the functions of each option); this index
holds their names only, with the one trait a `Model`'s own rules read (which viscosity forms
model a physical ν: an artificial viscosity is added only to one of those). So a `Model` is
validated without importing any physics module, and its entries are resolved from the
registries once, by `make_simulation` (`terms.model_terms`).

The built-in names are listed here; `terms.Registry` keeps the index in step with its
entries, so a name a script registers (``js.terms.VISCOSITY.register("mine", ...)``) is a
valid `Model` option from then on, in that process. A `Model` holds names, not code: a model
read back from JSON in another process (`io.model_from_json`) needs its user terms
registered there first (`unregistered` says which are missing).
"""

from __future__ import annotations

__all__ = ["FAMILIES", "add", "names", "physical", "remove", "unregistered"]

_NAMES: dict[str, dict[str, bool]] = {
    # family → option name → whether the option models a physical viscosity (viscosity only)
    "DENSITY": {"summation": False, "continuity": False, "continuity_divergence": False},
    "VISCOSITY": {"none": True, "monaghan": False, "simplified": False, "laplacian": True, "morris": True,
                  "morris_normalised": True},
    "SURFACE_TENSION": {"none": False, "csf": False, "csf_laplacian": False, "cohesion": False},
    "WALLS": {"none": False, "no_slip": False, "free_slip": False},
    "SHIFTING": {"transport_velocity": False, "fickian": False, "delta_plus": False},
}

FAMILIES: dict[str, str] = {
    "density": "DENSITY",
    "viscosity": "VISCOSITY",
    "artificial_viscosity": "VISCOSITY",
    "surface_tension": "SURFACE_TENSION",
    "walls": "WALLS",
}
"""`Model` field → the term family (registry) its option names."""


def names(family: str) -> tuple[str, ...]:
    """The option names of ``family`` (``"DENSITY"``, ``"VISCOSITY"``, ...), in order."""
    return tuple(_NAMES[family])


def physical(name: str) -> bool:
    """True for the viscosity options that model a kinematic viscosity ν (and for "none")."""
    return _NAMES["VISCOSITY"][name]


def add(family: str, name: str, *, is_physical: bool = False):
    """Index ``name`` as an option of ``family`` (called by `terms.Registry`)."""
    _NAMES[family][name] = bool(is_physical)


def remove(family: str, name: str):
    """Take ``name`` out of ``family``'s index (called by `terms.Registry`)."""
    _NAMES[family].pop(name, None)


def unregistered(fields: dict) -> list[tuple[str, str]]:
    """The ``(Model field, option)`` pairs of ``fields`` (a `Model`'s fields as a dict) whose
    option names no entry of this process's registries."""
    missing = []
    for field, family in FAMILIES.items():
        value = fields.get(field)
        if isinstance(value, str) and value not in _NAMES[family]:
            missing.append((field, value))
    shifting = fields.get("particle_shifting")
    if isinstance(shifting, str) and shifting not in _NAMES["SHIFTING"]:
        missing.append(("particle_shifting", shifting))
    return missing
