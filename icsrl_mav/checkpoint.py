"""Save and load trained networks: safetensors tensors plus one JSON metadata file.

A checkpoint is a directory::

    DIR/checkpoint.json          metadata (:class:`CheckpointMeta`) + sha256 of every tensor file
    DIR/<group>.safetensors      one file per named tensor group (e.g. ``model``, or
                                 ``navigation`` / ``stealth`` / ``breakthrough`` for DQN experts)

No pickle anywhere: tensors go through ``safetensors`` (a flat name -> tensor table), everything
else is JSON. ``torch.load`` is never used. Loading compares what the caller expects (model
class, model config, observation layout, scenario digest) with what was stored and raises
:class:`~icsrl_mav.errors.CheckpointError` naming every field that differs.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

from icsrl_mav.errors import CheckpointError

if TYPE_CHECKING:
    import torch

FORMAT = "icsrl-checkpoint/1"
META_FILE = "checkpoint.json"
_GROUP_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")


def package_version() -> str:
    """Installed version of ``icsrl-mav`` (``"unknown"`` when not installed)."""
    try:
        return metadata.version("icsrl-mav")
    except metadata.PackageNotFoundError:
        return "unknown"


@dataclass(frozen=True)
class CheckpointMeta:
    """Everything about a checkpoint except its tensors. All fields are JSON values."""

    model_class: str
    """Dotted name of the network class, e.g. ``icsrl_mav.intent.model.IntentLSTM``."""
    model_config: Mapping[str, Any]
    """Constructor arguments of the network (its architecture)."""
    observation_layout: Mapping[str, Any]
    """What the network reads, in order (feature names, window, frames); compared on load."""
    scenario_digest: str
    """``ScenarioConfig.digest()`` of the scenario the network was trained on."""
    command: str
    """The command line that produced the checkpoint."""
    seed: int
    """Seed of the training run."""
    metrics: Mapping[str, Any] = field(default_factory=dict)
    """Measured results (training loss, held-out metrics, wall time ...)."""
    package_version: str = field(default_factory=package_version)
    """Version of ``icsrl-mav`` that wrote the checkpoint."""
    extra: Mapping[str, Any] = field(default_factory=dict)
    """Anything else a component wants to keep (normalisation constants, scenario fields ...)."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "model_class": self.model_class,
            "model_config": dict(self.model_config),
            "observation_layout": dict(self.observation_layout),
            "scenario_digest": self.scenario_digest,
            "command": self.command,
            "seed": self.seed,
            "metrics": dict(self.metrics),
            "package_version": self.package_version,
            "extra": dict(self.extra),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> CheckpointMeta:
        required = ("model_class", "model_config", "observation_layout", "scenario_digest", "command", "seed")
        missing = [k for k in required if k not in data]
        if missing:
            raise CheckpointError(f"checkpoint metadata lacks field(s) {missing}")
        return cls(
            model_class=str(data["model_class"]),
            model_config=dict(data["model_config"]),
            observation_layout=dict(data["observation_layout"]),
            scenario_digest=str(data["scenario_digest"]),
            command=str(data["command"]),
            seed=int(data["seed"]),
            metrics=dict(data.get("metrics", {})),
            package_version=str(data.get("package_version", "unknown")),
            extra=dict(data.get("extra", {})),
        )


@dataclass(frozen=True)
class Checkpoint:
    """A loaded checkpoint: metadata and tensor groups (``group -> name -> tensor``, on CPU)."""

    directory: Path
    meta: CheckpointMeta
    groups: Mapping[str, Mapping[str, torch.Tensor]]

    def load_into(self, module: torch.nn.Module, group: str = "model") -> None:
        """Copy tensor group ``group`` into ``module`` (strict: same names and shapes)."""
        if group not in self.groups:
            raise CheckpointError(f"{self.directory}: no tensor group {group!r}; it has {sorted(self.groups)}")
        load_state(module, self.groups[group], origin=f"{self.directory}:{group}")


def describe_differences(stored: Any, expected: Any, path: str = "") -> list[str]:
    """Human-readable list of every place where two JSON-like values differ.

    Each line reads ``path: checkpoint has X, expected Y``; an empty list means equal.
    Floats compare with a relative tolerance of 1e-9 (JSON round trips).
    """
    where = path or "<root>"
    if isinstance(stored, Mapping) and isinstance(expected, Mapping):
        out: list[str] = []
        for key in sorted(set(stored) | set(expected), key=str):
            sub = f"{path}.{key}" if path else str(key)
            if key not in expected:
                out.append(f"{sub}: checkpoint has {stored[key]!r}, expected no such field")
            elif key not in stored:
                out.append(f"{sub}: checkpoint has no such field, expected {expected[key]!r}")
            else:
                out.extend(describe_differences(stored[key], expected[key], sub))
        return out
    if isinstance(stored, list | tuple) and isinstance(expected, list | tuple):
        if len(stored) != len(expected):
            return [
                f"{where}: checkpoint has {len(stored)} entries {list(stored)!r}, expected {len(expected)} "
                f"{list(expected)!r}"
            ]
        out = []
        for i, (a, b) in enumerate(zip(stored, expected, strict=True)):
            out.extend(describe_differences(a, b, f"{path}[{i}]"))
        return out
    if isinstance(stored, bool) or isinstance(expected, bool):
        return [] if stored is expected else [f"{where}: checkpoint has {stored!r}, expected {expected!r}"]
    if isinstance(stored, int | float) and isinstance(expected, int | float):
        if math.isclose(float(stored), float(expected), rel_tol=1e-9, abs_tol=0.0):
            return []
        return [f"{where}: checkpoint has {stored!r}, expected {expected!r}"]
    return [] if stored == expected else [f"{where}: checkpoint has {stored!r}, expected {expected!r}"]


def _jsonable(value: Any) -> Any:
    """Round-trip through JSON so tuples become lists (what a loaded checkpoint holds)."""
    return json.loads(json.dumps(value))


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def save_checkpoint(
    directory: str | Path,
    groups: Mapping[str, torch.nn.Module | Mapping[str, torch.Tensor]],
    meta: CheckpointMeta,
) -> Path:
    """Write ``groups`` (modules or name->tensor maps) and ``meta`` into ``directory``.

    Existing files of the same names are replaced; other files (a README) are left alone.
    Returns the path of the metadata file.
    """
    import torch
    from safetensors.torch import save_file

    if not groups:
        raise CheckpointError("save_checkpoint: need at least one tensor group")
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, dict[str, str]] = {}
    for name, value in groups.items():
        if not _GROUP_RE.match(name):
            raise CheckpointError(f"save_checkpoint: group name {name!r} must match {_GROUP_RE.pattern}")
        state = value.state_dict() if isinstance(value, torch.nn.Module) else dict(value)
        tensors = {k: v.detach().to("cpu").contiguous() for k, v in state.items()}
        path = out / f"{name}.safetensors"
        save_file(tensors, str(path), metadata={"format": FORMAT, "group": name})
        files[name] = {"file": path.name, "sha256": _sha256(path)}
    document = {"format": FORMAT, **_jsonable(meta.to_dict()), "tensor_groups": files}
    meta_path = out / META_FILE
    meta_path.write_text(json.dumps(document, indent=2, sort_keys=False) + "\n")
    return meta_path


def read_meta(directory: str | Path) -> CheckpointMeta:
    """Read only the metadata of a checkpoint directory."""
    return CheckpointMeta.from_dict(_read_document(Path(directory)))


def _read_document(directory: Path) -> dict[str, Any]:
    meta_path = directory / META_FILE
    if not meta_path.is_file():
        raise CheckpointError(f"{directory}: not a checkpoint (no {META_FILE})")
    try:
        document = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{meta_path}: corrupt JSON ({exc})") from None
    if document.get("format") != FORMAT:
        raise CheckpointError(f"{meta_path}: format {document.get('format')!r}, expected {FORMAT!r}")
    return document


def load_checkpoint(
    directory: str | Path,
    *,
    model_class: str | None = None,
    model_config: Mapping[str, Any] | None = None,
    observation_layout: Mapping[str, Any] | None = None,
    scenario_digest: str | None = None,
) -> Checkpoint:
    """Load a checkpoint and check it against what the caller expects.

    Every ``expected`` argument left ``None`` is not checked. On any mismatch, raises
    :class:`CheckpointError` listing each differing field with the stored and the expected
    value. Tensor files are verified against their recorded sha256.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    root = Path(directory)
    document = _read_document(root)
    meta = CheckpointMeta.from_dict(document)
    problems: list[str] = []
    if model_class is not None and meta.model_class != model_class:
        problems.append(f"model_class: checkpoint has {meta.model_class!r}, expected {model_class!r}")
    if model_config is not None:
        problems += describe_differences(meta.model_config, _jsonable(dict(model_config)), "model_config")
    if observation_layout is not None:
        problems += describe_differences(
            meta.observation_layout, _jsonable(dict(observation_layout)), "observation_layout"
        )
    if scenario_digest is not None and meta.scenario_digest != scenario_digest:
        problems.append(f"scenario_digest: checkpoint has {meta.scenario_digest!r}, expected {scenario_digest!r}")
    if problems:
        raise CheckpointError(f"{root}: checkpoint does not match:\n  " + "\n  ".join(problems))

    groups: dict[str, dict[str, torch.Tensor]] = {}
    for name, entry in dict(document.get("tensor_groups", {})).items():
        path = root / str(entry["file"])
        if not path.is_file():
            raise CheckpointError(f"{root}: tensor file {path.name} of group {name!r} is missing")
        digest = _sha256(path)
        if digest != entry.get("sha256"):
            raise CheckpointError(f"{path}: sha256 {digest[:12]}... differs from the recorded {entry.get('sha256')}")
        try:
            groups[name] = load_file(str(path), device="cpu")
        except SafetensorError as exc:
            raise CheckpointError(f"{path}: unreadable safetensors file ({exc})") from None
    if not groups:
        raise CheckpointError(f"{root}: checkpoint lists no tensor groups")
    return Checkpoint(directory=root, meta=meta, groups=groups)


def load_state(module: torch.nn.Module, tensors: Mapping[str, torch.Tensor], origin: str = "checkpoint") -> None:
    """Copy ``tensors`` into ``module``; raise :class:`CheckpointError` naming missing, extra or reshaped tensors."""
    own = module.state_dict()
    problems = [f"missing tensor {k!r} (shape {tuple(v.shape)})" for k, v in own.items() if k not in tensors]
    problems += [f"unexpected tensor {k!r} (shape {tuple(v.shape)})" for k, v in tensors.items() if k not in own]
    problems += [
        f"tensor {k!r}: checkpoint shape {tuple(tensors[k].shape)}, module shape {tuple(v.shape)}"
        for k, v in own.items()
        if k in tensors and tuple(tensors[k].shape) != tuple(v.shape)
    ]
    if problems:
        raise CheckpointError(f"{origin}: tensors do not fit {type(module).__name__}:\n  " + "\n  ".join(problems))
    module.load_state_dict(dict(tensors), strict=True)
