"""Save and load trained networks: safetensors tensors plus one JSON metadata file.

A checkpoint is a directory::

    DIR/checkpoint.json          metadata (:class:`CheckpointMeta`) + sha256 of every tensor file
    DIR/<group>.safetensors      one file per named tensor group (e.g. ``model``, or
                                 ``navigation`` / ``stealth`` / ``breakthrough`` for DQN experts)

No pickle anywhere: tensors go through ``safetensors`` (a flat name -> tensor table), everything
else is JSON. ``torch.load`` is never used. Loading compares what the caller expects (model
class, model config, observation layout, scenario digest) with what was stored and raises
:class:`~icsrl_mav.errors.CheckpointError` naming every field that differs.

Every file is treated as hostile input: JSON must be UTF-8, at most ``MAX_JSON_BYTES`` and
nested at most as deep as the parser allows, and each field has its type checked; a tensor file
must lie inside the checkpoint directory (no ``..``, absolute path or symlink out), and its
safetensors header (read without loading the tensors) must describe float32 tensors whose byte
sizes fit the file, so that :func:`tensor_headers` can check declared shapes before a network is
built. Loaded tensors must be finite. Each error names the file and the field.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import struct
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
MANIFEST = "ensemble.json"
"""An ensemble policy folder's manifest (experts in order, switch rule, method; ``agents/ensemble.py``)."""
_GROUP_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")
MAX_JSON_BYTES = 16 * 1024 * 1024
"""Largest metadata or manifest file read (the shipped ones are under 20 kB)."""
MAX_HEADER_BYTES = 1024 * 1024
"""Largest safetensors header read (the shipped ones are under 1 kB)."""
TENSOR_DTYPE = "F32"
"""The one tensor dtype a checkpoint may hold (safetensors' name for float32)."""
_ITEM_BYTES = {"F64": 8, "F32": 4, "F16": 2, "BF16": 2, "I64": 8, "I32": 4, "I16": 2, "I8": 1, "U8": 1, "BOOL": 1}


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
    def from_dict(cls, data: Mapping[str, Any], origin: str = "checkpoint metadata") -> CheckpointMeta:
        """Build from a parsed ``checkpoint.json``; :class:`CheckpointError` naming ``origin`` and the
        field for a missing field or one of the wrong type."""
        if not isinstance(data, Mapping):
            raise CheckpointError(f"{origin}: expected a JSON object, got {_kind(data)}")
        required = ("model_class", "model_config", "observation_layout", "scenario_digest", "command", "seed")
        missing = [k for k in required if k not in data]
        if missing:
            raise CheckpointError(f"{origin}: checkpoint metadata lacks field(s) {missing}")
        for key in ("model_class", "scenario_digest", "command", "package_version"):
            if key in data and not isinstance(data[key], str):
                raise CheckpointError(f"{origin}: field {key!r} must be a string, got {_kind(data[key])}")
        for key in ("model_config", "observation_layout", "metrics", "extra"):
            if key in data and not isinstance(data[key], dict):
                raise CheckpointError(f"{origin}: field {key!r} must be an object, got {_kind(data[key])}")
        if not isinstance(data["seed"], int) or isinstance(data["seed"], bool):
            raise CheckpointError(f"{origin}: field 'seed' must be an integer, got {_kind(data['seed'])}")
        return cls(
            model_class=data["model_class"],
            model_config=dict(data["model_config"]),
            observation_layout=dict(data["observation_layout"]),
            scenario_digest=data["scenario_digest"],
            command=data["command"],
            seed=data["seed"],
            metrics=dict(data.get("metrics", {})),
            package_version=data.get("package_version", "unknown"),
            extra=dict(data.get("extra", {})),
        )


def _kind(value: Any) -> str:
    """A JSON value's type and a short excerpt, for error messages."""
    text = repr(value)
    return f"{type(value).__name__} {text[:40]}{'...' if len(text) > 40 else ''}"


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
    root = Path(directory)
    return CheckpointMeta.from_dict(_read_document(root), str(root / META_FILE))


def read_json(path: Path) -> Any:
    """The JSON value in ``path``; :class:`CheckpointError` naming the file if it is missing, larger
    than ``MAX_JSON_BYTES``, not UTF-8, not JSON or nested too deeply."""
    try:
        size = path.stat().st_size
        if size > MAX_JSON_BYTES:
            raise CheckpointError(f"{path}: {size} bytes, more than the {MAX_JSON_BYTES} a metadata file may have")
        text = path.read_bytes().decode("utf-8")
        return json.loads(text)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: missing") from None
    except OSError as exc:
        raise CheckpointError(f"{path}: unreadable ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise CheckpointError(f"{path}: not UTF-8 (byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{path}: corrupt JSON ({exc})") from None
    except RecursionError:
        raise CheckpointError(f"{path}: JSON nested too deeply") from None
    except ValueError as exc:  # an integer of more digits than int() converts
        raise CheckpointError(f"{path}: unusable JSON ({exc})") from None


def _read_document(directory: Path) -> dict[str, Any]:
    meta_path = directory / META_FILE
    if not meta_path.is_file():
        raise CheckpointError(f"{directory}: not a checkpoint (no {META_FILE})")
    inside(directory, META_FILE, str(meta_path))  # a symlink out is not read
    document = read_json(meta_path)
    if not isinstance(document, dict):
        raise CheckpointError(f"{meta_path}: expected a JSON object, got {_kind(document)}")
    if document.get("format") != FORMAT:
        raise CheckpointError(f"{meta_path}: field 'format' is {document.get('format')!r}, expected {FORMAT!r}")
    return document


def is_policy_folder(folder: Path) -> bool:
    """Whether ``folder`` holds one policy: an ensemble manifest or a single checkpoint."""
    return (folder / MANIFEST).is_file() or (folder / META_FILE).is_file()


def inside(root: Path, relative: str, origin: str) -> Path:
    """``root / relative`` if it names a path inside ``root`` (after following symlinks), else
    :class:`CheckpointError` naming ``origin`` (the file and field that gave ``relative``)."""
    if not relative or "\x00" in relative or os.path.isabs(relative) or ".." in Path(relative).parts:
        raise CheckpointError(f"{origin}: {relative!r} is not a path inside {root}")
    path = root / relative
    base = root.resolve()
    if not path.resolve().is_relative_to(base):
        raise CheckpointError(f"{origin}: {relative!r} resolves to {path.resolve()}, outside {base}")
    return path


@dataclass(frozen=True)
class TensorHeader:
    """One tensor as a safetensors header declares it (read without loading the data)."""

    dtype: str
    shape: tuple[int, ...]
    nbytes: int


def _tensor_files(root: Path, document: Mapping[str, Any]) -> dict[str, tuple[Path, str]]:
    """``group -> (tensor file, recorded sha256)`` from the metadata, each file checked to lie inside ``root``."""
    meta_path = root / META_FILE
    table = document.get("tensor_groups", {})
    if not isinstance(table, dict):
        raise CheckpointError(f"{meta_path}: field 'tensor_groups' must be an object, got {_kind(table)}")
    files: dict[str, tuple[Path, str]] = {}
    for name, entry in table.items():
        where = f"{meta_path}: tensor_groups.{name}"
        if not isinstance(entry, dict) or not isinstance(entry.get("file"), str):
            raise CheckpointError(f"{where}.file must be a string, got {_kind(entry)}")
        if not isinstance(entry.get("sha256"), str):
            raise CheckpointError(f"{where}.sha256 must be a string, got {_kind(entry.get('sha256'))}")
        path = inside(root, entry["file"], f"{where}.file")
        if not path.is_file():
            raise CheckpointError(f"{where}.file: tensor file {entry['file']} is missing")
        files[name] = (path, entry["sha256"])
    if not files:
        raise CheckpointError(f"{meta_path}: field 'tensor_groups' lists no tensor groups")
    return files


def read_header(path: Path) -> dict[str, TensorHeader]:
    """The tensors a safetensors file declares, checked against the file's size (every tensor's byte
    range inside the data, its byte size that of its shape and dtype) and its dtype ``TENSOR_DTYPE``."""
    try:
        size = path.stat().st_size
        with path.open("rb") as f:
            head = f.read(8)
            n = struct.unpack("<Q", head)[0] if len(head) == 8 else -1
            if not 0 < n <= min(MAX_HEADER_BYTES, size - 8):
                raise CheckpointError(f"{path}: header size {n} does not fit the file ({size} bytes)")
            header = json.loads(f.read(n).decode("utf-8"))
    except OSError as exc:
        raise CheckpointError(f"{path}: unreadable ({exc.strerror or exc})") from None
    except (ValueError, RecursionError):  # not UTF-8, not JSON, a 5,000-digit integer, nested too deeply
        raise CheckpointError(f"{path}: header is not valid JSON (not a safetensors file)") from None
    if not isinstance(header, dict):
        raise CheckpointError(f"{path}: header is {_kind(header)}, expected a JSON object")
    data_bytes = size - 8 - n
    tensors: dict[str, TensorHeader] = {}
    for name, entry in header.items():
        if name == "__metadata__":
            continue
        where = f"{path}: tensor {name!r}"
        if not isinstance(entry, dict):
            raise CheckpointError(f"{where}: header entry is {_kind(entry)}")
        dtype, shape, offsets = entry.get("dtype"), entry.get("shape"), entry.get("data_offsets")
        if dtype != TENSOR_DTYPE:
            raise CheckpointError(f"{where}: dtype {dtype!r}, expected {TENSOR_DTYPE!r} (float32)")
        if not _ints(shape) or not _ints(offsets) or len(offsets) != 2:
            raise CheckpointError(f"{where}: shape {shape!r} / data_offsets {offsets!r} are not non-negative integers")
        nbytes = math.prod(shape) * _ITEM_BYTES[dtype]
        if not offsets[0] <= offsets[1] <= data_bytes or offsets[1] - offsets[0] != nbytes:
            raise CheckpointError(
                f"{where}: shape {shape} needs {nbytes} bytes, data_offsets {offsets} of {data_bytes} in the file"
            )
        tensors[name] = TensorHeader(dtype, tuple(shape), nbytes)
    return tensors


def _ints(value: Any) -> bool:
    return isinstance(value, list) and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value)


def tensor_headers(directory: str | Path) -> dict[str, dict[str, TensorHeader]]:
    """``group -> tensor name -> header`` of a checkpoint, read without loading any tensor: what
    a loader compares a model's declared shapes with before building the model."""
    root = Path(directory)
    return {name: read_header(path) for name, (path, _) in _tensor_files(root, _read_document(root)).items()}


def check_shapes(directory: str | Path, group: str, expected: Mapping[str, tuple[int, ...]], declared_by: str) -> None:
    """:class:`CheckpointError` unless tensor group ``group`` declares exactly the tensors and shapes
    ``expected`` (what the metadata field ``declared_by`` describes), checked from the headers alone."""
    root = Path(directory)
    headers = tensor_headers(root)
    if group not in headers:
        raise CheckpointError(f"{root / META_FILE}: tensor_groups: no group {group!r}; it has {sorted(headers)}")
    stored = {k: v.shape for k, v in headers[group].items()}
    problems = [f"missing tensor {k!r} {v}" for k, v in expected.items() if k not in stored]
    problems += [f"unexpected tensor {k!r} {v}" for k, v in stored.items() if k not in expected]
    problems += [
        f"tensor {k!r} is {stored[k]}, {declared_by} gives {v}" for k, v in expected.items() if stored.get(k, v) != v
    ]
    if problems:
        raise CheckpointError(
            f"{root / META_FILE}: field {declared_by} does not match the tensors in {group}.safetensors: "
            + "; ".join(problems)
        )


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
    meta = CheckpointMeta.from_dict(document, str(root / META_FILE))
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
        raise CheckpointError(f"{root / META_FILE}: checkpoint does not match:\n  " + "\n  ".join(problems))

    groups: dict[str, dict[str, torch.Tensor]] = {}
    for name, (path, recorded) in _tensor_files(root, document).items():
        read_header(path)  # dtype and sizes against the file before anything is allocated
        digest = _sha256(path)
        if digest != recorded:
            raise CheckpointError(f"{path}: sha256 {digest[:12]}... differs from the recorded {recorded}")
        try:
            groups[name] = load_file(str(path), device="cpu")
        except SafetensorError as exc:
            raise CheckpointError(f"{path}: unreadable safetensors file ({exc})") from None
        for key, tensor in groups[name].items():
            if not bool(tensor.isfinite().all()):
                bad = int((~tensor.isfinite()).sum())
                raise CheckpointError(f"{path}: tensor {key!r} has {bad} non-finite value(s) (NaN or inf)")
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
