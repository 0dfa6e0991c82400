"""Config of the replay node: its model ``Config`` and ``validate`` (errors name the file and field).

``recording`` is a run directory (or its ``recording.blr``): absolute, or relative to the
scenario file's folder; ``validate`` makes it absolute, so the node finds it from any cwd.
"""

from __future__ import annotations

from pathlib import Path

from blacklion.fields import ScenarioError
from blacklion.models import Table, checked, key


class Config(Table):
    recording: str = key("the run directory (or recording.blr) to replay", "")
    names: list = key("message names (globs) to publish at their recorded ticks", [], items=str)


def resolve(value: str, source: str) -> Path:
    """The recording a configured path names (see the module docstring)."""
    p = Path(value).expanduser()
    if not p.is_absolute() and Path(source).suffix == ".toml":
        p = Path(source).resolve().parent / p
    if p.is_dir():
        p = p / "recording.blr"
    return p.resolve()


def validate(config: dict, source: str, field: str) -> dict:
    c = checked(Config, config, source, field)
    if not c["recording"]:
        raise ScenarioError(source, f"{field}.recording", "required: the run directory to replay")
    rec = resolve(c["recording"], source)
    if not rec.is_file():
        raise ScenarioError(source, f"{field}.recording", f"no recording at {rec}")
    if not c["names"] or not all(isinstance(n, str) and n for n in c["names"]):
        raise ScenarioError(
            source, f"{field}.names", "must be a non-empty list of message names (globs)"
        )
    return {**c, "recording": str(rec)}
