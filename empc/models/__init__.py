"""Plant models and their registry: ``plant.model = "..."`` names one of them.

Built in: ``"linear"`` (:mod:`.linear`, the linear hybrid plant written in the config) and
``"nutrunner"`` (:mod:`.nutrunner`, the reference plant with its parameter table, MPC and
observer defaults, scenarios, baselines, metrics and plots). A user registers a model of their
own from Python, without editing empc::

    from empc.models import register
    from empc.models.base import PlantModel

    class MyPlant(PlantModel):
        name = "my_plant"
        ...

    register(MyPlant())

Built-in models are imported when first asked for (the registry imports none of them).
"""

from __future__ import annotations

import importlib
from pathlib import Path

from .base import ObserverDefaults, ParsedPlant, PlantModel, SensorDefaults

__all__ = ["PlantModel", "ParsedPlant", "SensorDefaults", "ObserverDefaults", "register",
           "unregister", "get_model", "model_names", "default_config_path", "BUILTIN"]

#: Built-in models: name -> module holding ``MODEL``.
BUILTIN = {"linear": "empc.models.linear", "nutrunner": "empc.models.nutrunner.model"}
#: The model of the shipped default config, and that config.
DEFAULT_MODEL = "nutrunner"

_REGISTRY: dict[str, PlantModel] = {}


def register(model: PlantModel, *, replace: bool = False) -> PlantModel:
    """Make ``model`` available as ``plant.model = model.name``; returns it.

    Raises ``ValueError`` for a model that is not a :class:`PlantModel`, has no valid name,
    or whose name is taken (unless ``replace``).
    """
    if not isinstance(model, PlantModel):
        raise ValueError(f"register: {model!r} is not an empc.models.base.PlantModel")
    name = model.name
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"register: model name must be an identifier, got {name!r}")
    if not replace and (name in _REGISTRY or name in BUILTIN):
        raise ValueError(f"register: a model named {name!r} exists (pass replace=True to replace it)")
    _REGISTRY[name] = model
    return model


def unregister(name: str) -> None:
    """Remove a user-registered model (built-ins come back on the next :func:`get_model`)."""
    _REGISTRY.pop(name, None)


def get_model(name: str) -> PlantModel:
    """The model registered as ``name``; ``KeyError`` naming the known models otherwise."""
    if name in _REGISTRY:
        return _REGISTRY[name]
    if isinstance(name, str) and name in BUILTIN:
        _REGISTRY[name] = importlib.import_module(BUILTIN[name]).MODEL
        return _REGISTRY[name]
    raise KeyError(f"unknown model {name!r}; choose one of {model_names()}")


def model_names() -> tuple[str, ...]:
    """Names of the built-in and registered models."""
    return tuple(dict.fromkeys([*BUILTIN, *_REGISTRY]))


def default_config_path() -> Path:
    """The shipped default config (the reference model's)."""
    return Path(__file__).resolve().parent.parent / "data" / f"{DEFAULT_MODEL}.toml"
