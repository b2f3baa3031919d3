"""Task registry: names to classes; unknown names raise ConfigError listing the known ones."""
from __future__ import annotations

from core.errors import ConfigError

_TASKS: dict[str, type] = {}


def register(cls):
    _TASKS[cls.name] = cls
    return cls


def task_names() -> list[str]:
    return sorted(_TASKS)


def task_class(name: str) -> type:
    try:
        return _TASKS[name]
    except KeyError:
        raise ConfigError(f"unknown task {name!r}; known tasks: {', '.join(task_names())}") from None


def make_task(name: str, **config):
    """The task ``name`` with its settings; a setting it does not take is refused by name."""
    cls = task_class(name)
    unknown = sorted(set(config) - set(cls.settings()))
    if unknown:
        raise ConfigError(f"task {name!r} has no settings {unknown}; it takes {cls.settings()}")
    return cls(**config)
