"""Hardware backends picked by name: one registry per kind of device, one entry per backend.

In the manner of lerobot's cameras and motors: each kind (an arm source, a camera source,
a hand) is a Protocol its service drives; each backend registers a name, a settings
dataclass that checks itself (its fields are its flags, :mod:`common.flags`) and a factory
that builds it from those settings and the service's context (its Zenoh session, its
robot). A service offers ``--arm NAME`` (say), adds every backend's flags under the
backend's name (``--kortex-ip``), and builds the one asked for. Adding a backend is one
module with a settings class and a factory, registered in its kind's table
(docs/extending.md).
"""

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from common.flags import add_flags, build

T = TypeVar("T")


@dataclass(frozen=True)
class NoSettings:
    """The settings of a backend that needs none beyond its service's context."""


class BackendError(RuntimeError):
    """A backend that cannot start: its library is missing, its device does not answer."""


@dataclass(frozen=True)
class Backend(Generic[T]):
    name: str
    summary: str
    settings: type  # a dataclass; its fields are the backend's flags
    make: Callable[[Any, Any], T]  # (settings, context) → the device
    check: Callable[[], None] | None = None  # raises BackendError before any connection


class Registry(Generic[T]):
    """The backends of one kind of device, by name."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._backends: dict[str, Backend[T]] = {}

    def register(
        self,
        name: str,
        summary: str,
        settings: type,
        make: Callable[[Any, Any], T],
        check: Callable[[], None] | None = None,
    ) -> None:
        if name in self._backends:
            raise ValueError(f"{self.kind} backend {name!r} is registered already")
        self._backends[name] = Backend(name, summary, settings, make, check)

    def names(self) -> list[str]:
        return list(self._backends)

    def __getitem__(self, name: str) -> Backend[T]:
        try:
            return self._backends[name]
        except KeyError:
            raise ValueError(
                f"no {self.kind} backend {name!r}; known: {', '.join(self._backends)}"
            ) from None

    def add_arguments(self, parser: argparse.ArgumentParser, default: str) -> None:
        """``--{kind} NAME`` and every backend's settings as flags, in a group per backend."""
        parser.add_argument(
            f"--{self.kind}",
            choices=self.names(),
            default=default,
            help=f"the {self.kind} backend: "
            + "; ".join(f"{b.name}: {b.summary}" for b in self._backends.values()),
        )
        for backend in self._backends.values():
            group = parser.add_argument_group(f"{self.kind} backend {backend.name}")
            add_flags(group, backend.settings, f"{backend.name}_")

    def settings_from(self, name: str, args: argparse.Namespace) -> Any:
        """The chosen backend's settings from the command line (ValueError if invalid)."""
        return build(self[name].settings, args, f"{name}_")

    def create(self, name: str, settings: Any, context: Any) -> T:
        backend = self[name]
        if not isinstance(settings, backend.settings):
            raise TypeError(f"{self.kind} {name} takes {backend.settings.__name__} settings")
        return backend.make(settings, context)

    def check(self, name: str) -> None:
        """Fail early, before any connection, when the backend cannot run here."""
        check = self[name].check
        if check is not None:
            check()
