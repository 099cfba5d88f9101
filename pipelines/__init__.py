"""Named, versioned csgfit pipelines: YAML configs validated into frozen :class:`PipelineConfig` values.

    >>> import pipelines
    >>> cfg = pipelines.load("default")          # or a path to a .yaml file
    >>> cfg.fit.stage, cfg.fit["refine_steps"]
    ('regpn_refine', 60)
    >>> fast = pipelines.with_overrides(cfg, **{"fit.refine_steps": 10})

A config names csgfit's stages by registry key (:mod:`pipelines.schema`); this package imports
nothing of csgfit or regpn. Every error is a :class:`PipelineError` (a ``ValueError``) with a
one-line message that names the offending key.
"""
from __future__ import annotations

import difflib
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping

from . import schema as _schema

__all__ = ["PipelineConfig", "StageConfig", "FrozenDict", "PipelineError", "load", "available", "from_dict",
           "with_overrides", "CONFIG_DIR"]

#: Folder of the built-in pipelines (``<name>.yaml``).
CONFIG_DIR = Path(__file__).resolve().parent / "configs"
_STAGED = tuple(s for s in _schema.SECTIONS if s != "output")


class PipelineError(ValueError):
    """An unknown pipeline or an invalid pipeline configuration (one-line message)."""

    def __init__(self, message: str = "") -> None:
        super().__init__(" ".join(str(message).split()))


class FrozenDict(Mapping):
    """An immutable, hashable mapping (lists inside are stored as tuples)."""

    __slots__ = ("_data", "_hash")

    def __init__(self, data: Mapping[str, Any] = ()) -> None:
        self._data = {k: _freeze(v) for k, v in dict(data).items()}
        self._hash = None

    def __getitem__(self, key: str) -> Any:
        return self._data[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __hash__(self) -> int:
        if self._hash is None:
            self._hash = hash(tuple(sorted(self._data.items())))
        return self._hash

    def __reduce__(self):
        return (FrozenDict, (self.to_dict(),))

    def __repr__(self) -> str:
        return f"FrozenDict({self._data!r})"

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (tuples back to lists)."""
        return {k: _thaw(v) for k, v in self._data.items()}


@dataclass(frozen=True)
class StageConfig:
    """One staged section: the registry key of its stage and the stage's (validated, complete) parameters."""

    stage: str
    params: FrozenDict

    def __getitem__(self, key: str) -> Any:
        return self.params[key]

    def get(self, key: str, default: Any = None) -> Any:
        return self.params.get(key, default)

    def to_dict(self) -> dict[str, Any]:
        return {"stage": self.stage, **self.params.to_dict()}


@dataclass(frozen=True)
class PipelineConfig:
    """A validated pipeline. Every parameter is present (defaults filled in); see :mod:`pipelines.schema`."""

    name: str
    version: int
    description: str
    preprocess: StageConfig
    segmentation: StageConfig
    fit: StageConfig
    assemble: StageConfig
    output: FrozenDict
    source: str = "<dict>"

    def stages(self) -> dict[str, StageConfig]:
        """The staged sections in run order."""
        return {s: getattr(self, s) for s in _STAGED}

    def to_dict(self) -> dict[str, Any]:
        """Plain dict in the YAML layout (``source`` left out); ``from_dict(cfg.to_dict())`` equals ``cfg``."""
        out: dict[str, Any] = {"name": self.name, "version": self.version, "description": self.description}
        out.update({s: c.to_dict() for s, c in self.stages().items()})
        out["output"] = self.output.to_dict()
        return out


def available() -> list[str]:
    """Names of the built-in pipelines."""
    return sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))


def load(name_or_path: "str | os.PathLike | PipelineConfig") -> PipelineConfig:
    """A built-in pipeline by name (see :func:`available`) or a YAML file by path, validated.

    Raises
    ------
    PipelineError
        Unknown name, missing or unreadable file, invalid YAML, invalid content.
    """
    if isinstance(name_or_path, PipelineConfig):
        return name_or_path
    if not isinstance(name_or_path, (str, os.PathLike)):
        raise PipelineError(f"pipeline must be a name or a path, got {type(name_or_path).__name__}")
    text = os.fspath(name_or_path)
    is_path = isinstance(name_or_path, os.PathLike) or text.endswith((".yaml", ".yml")) or os.sep in text
    if is_path:
        path = Path(text)
    else:
        path = CONFIG_DIR / f"{text}.yaml"
        if not path.is_file():
            hint = _suggest(text, available())
            raise PipelineError(f"unknown pipeline {text!r}{hint}; available: {', '.join(available())}")
    return _load_file(path, builtin=not is_path)


def from_dict(data: Mapping[str, Any], *, name: str | None = None, source: str = "<dict>") -> PipelineConfig:
    """Validate a config mapping (the YAML layout) into a :class:`PipelineConfig`."""
    if not isinstance(data, Mapping):
        raise PipelineError(f"pipeline {source}: the config must be a mapping, got {type(data).__name__}")
    label = data.get("name", name) if isinstance(data.get("name", name), str) else name
    where = f"pipeline {label or source!r}"
    if data.get("version") == 1:
        data, dropped = _schema.upgrade_v1(dict(data))
        if dropped:
            warnings.warn(f"{where}: config format version 1; ignored the keys version 2 removed: "
                          f"{', '.join(dropped)} (see pipelines.schema)", stacklevel=2)
    allowed = set(_schema.TOP_LEVEL) | set(_schema.SECTIONS)
    for key in data:
        if key not in allowed:
            raise PipelineError(f"{where}: unknown key {key!r}{_suggest(key, allowed)} "
                                f"(known: {', '.join(sorted(allowed))})")
    top = {}
    for key, param in _schema.TOP_LEVEL.items():
        value = data.get(key, param.default)
        if key == "name" and value is None:
            value = name or "unnamed"
        top[key] = _check(param, value, f"{where}: {key}")
    where = f"pipeline {top['name']!r}"
    sections = {s: _section(s, data.get(s), where) for s in _STAGED}
    output = _values("output", _schema.OUTPUT, _mapping(data.get("output"), "output", where), where, "")
    return PipelineConfig(name=top["name"], version=top["version"], description=top["description"],
                          output=FrozenDict(output), source=source, **sections)


def with_overrides(cfg: PipelineConfig, overrides: Mapping[str, Any] | None = None, /, **dotted: Any
                   ) -> PipelineConfig:
    """A copy of ``cfg`` with values replaced by dotted keys, re-validated.

    Keys are ``"section.param"`` (``"fit.refine_steps"``), ``"section.stage"``, or a top-level key
    (``"description"``); ``section__param`` also works as a keyword. Changing a section's stage resets
    its parameters to the new stage's defaults before the other overrides apply.

        >>> with_overrides(cfg, **{"fit.refine_steps": 10, "preprocess.target_points": 5000})
    """
    changes = {**dict(overrides or {}), **dotted}
    data = cfg.to_dict()
    keyed = [(k.replace("__", "."), v) for k, v in changes.items()]
    for key, value in sorted(keyed, key=lambda kv: not kv[0].endswith(".stage")):  # stages first
        section, _, param = key.partition(".")
        if not param:
            data[section] = value
            continue
        if section not in _schema.SECTIONS:
            raise PipelineError(f"pipeline {cfg.name!r}: unknown override {key!r} (sections: "
                                f"{', '.join(_schema.SECTIONS)})")
        if param == "stage" and section in _STAGED and data[section].get("stage") != value:
            data[section] = {"stage": value}
        else:
            data[section][param] = value
    return from_dict(data, name=cfg.name, source=cfg.source)


# ---------------------------------------------------------------------------------------------
# helpers


def _load_file(path: Path, *, builtin: bool) -> PipelineConfig:
    import yaml

    shown = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise PipelineError(f"pipeline file {shown!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise PipelineError(f"cannot read pipeline file {shown!r}: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1} column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or "syntax error"
        raise PipelineError(f"pipeline file {shown!r} is not valid YAML{at}: {problem}") from None
    if data is None:
        data = {}
    source = f"builtin:{path.stem}" if builtin else shown
    return from_dict(data, name=path.stem, source=source)


def _section(section: str, raw: Any, where: str) -> StageConfig:
    values = dict(_mapping(raw, section, where))
    stage = values.pop("stage", _schema.DEFAULT_STAGE[section])
    known = _schema.STAGES[section]
    if not isinstance(stage, str) or stage not in known:
        raise PipelineError(f"{where}: unknown {section} stage {stage!r}{_suggest(str(stage), known)} "
                            f"(known: {', '.join(known)})")
    params = _values(section, known[stage], values, where, f" for stage {stage}")
    return StageConfig(stage=stage, params=FrozenDict(params))


def _values(section: str, spec: Mapping[str, _schema.Param], values: Mapping[str, Any], where: str,
            context: str) -> dict[str, Any]:
    for key in values:
        if key not in spec:
            known = ", ".join(spec) or "none"
            raise PipelineError(f"{where}: unknown key '{section}.{key}'{context}{_suggest(key, spec)} "
                                f"(known: {known})")
    out = {k: _check(p, values.get(k, p.default), f"{where}: {section}.{k}") for k, p in spec.items()}
    try:
        _schema.check_rules(section, out, f"{where}: {section}")
    except ValueError as exc:
        raise PipelineError(str(exc)) from None
    return out


def _mapping(raw: Any, section: str, where: str) -> Mapping[str, Any]:
    if raw is None:
        return {}
    if not isinstance(raw, Mapping):
        raise PipelineError(f"{where}: section {section!r} must be a mapping, got {raw!r}")
    return raw


def _check(param: _schema.Param, value: Any, where: str) -> Any:
    try:
        return _schema.check_value(param, value, where)
    except ValueError as exc:
        raise PipelineError(str(exc)) from None


def _suggest(word: str, options) -> str:
    close = difflib.get_close_matches(word, list(options), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _freeze(v: Any) -> Any:
    if isinstance(v, Mapping):
        return FrozenDict(v)
    if isinstance(v, (list, tuple)):
        return tuple(_freeze(x) for x in v)
    return v


def _thaw(v: Any) -> Any:
    if isinstance(v, FrozenDict):
        return v.to_dict()
    if isinstance(v, tuple):
        return [_thaw(x) for x in v]
    return v
