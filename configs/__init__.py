"""The built-in configuration files, shipped inside the installed package.

In a checkout this is the ``configs/`` folder at the top of the repository;
installed (``pip install .``) it is the ``flowland_configs`` package, so both
console scripts find their files from any folder.  Neither side owns them:
the emulator and the ground station read the same ``vehicle.toml`` and
``camera.toml``, so SITL and hardware fly the same numbers.

A user's own file always wins: every command takes a path, and
:func:`scenario` takes a folder before it looks for a built-in name.
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["DIR", "path", "scenario", "scenario_names"]


def _root() -> Path:
    # A regular (non-zip) package: its resources are files on disk.  The wheel
    # is never installed zipped, so as_file() would be a no-op here.
    root = resources.files(__name__)
    if not isinstance(root, Path):
        root = Path(str(root))
    return root


DIR = _root()


def path(name: str) -> Path:
    """A built-in file by name (``"vehicle.toml"``); FileNotFoundError names it."""
    p = DIR / name
    if not p.is_file():
        raise FileNotFoundError(f"built-in config {name!r} is not in {DIR}")
    return p


def scenario_names() -> list[str]:
    """The built-in scenarios (folders of ``scenarios/``)."""
    return sorted(p.name for p in (DIR / "scenarios").iterdir()
                  if (p / "world.toml").is_file() and (p / "mission.toml").is_file())


def scenario(name_or_path: str | Path) -> Path:
    """A scenario folder: a path to a folder holding ``world.toml`` and
    ``mission.toml``, else the name of a built-in one (``land_sine``).

    ValueError says what was looked for and what exists."""
    p = Path(name_or_path)
    if p.is_dir():
        if not ((p / "world.toml").is_file() and (p / "mission.toml").is_file()):
            raise ValueError(f"{p} is not a scenario folder (needs world.toml and mission.toml)")
        return p
    # "configs/scenarios/land_sine" typed outside a checkout means the built-in one.
    builtin = DIR / "scenarios" / p.name
    if len(p.parts) <= 1 or p.parts[-2:-1] == ("scenarios",):
        if (builtin / "world.toml").is_file() and (builtin / "mission.toml").is_file():
            return builtin
    raise ValueError(f"{name_or_path} is neither a scenario folder nor a built-in scenario "
                     f"(built-in: {', '.join(scenario_names())})")
