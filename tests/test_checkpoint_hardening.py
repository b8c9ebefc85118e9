"""A broken or hostile policy folder is refused before anything is built from it.

Each case breaks a copy of the shipped ``policies/ics/static`` one way and runs the real command,
``icsrl evaluate --method ics --policy DIR --episodes 1``: exit 2, one ``error:`` line naming the
bad file and the field, no traceback. The size cases also prove that no network was built (the
refusal comes from the safetensors header and the metadata alone), and the path cases that the
file outside the folder was never opened.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

from icsrl_mav.agents.ensemble import load_ensemble
from icsrl_mav.agents.network import DuelingQNetwork
from icsrl_mav.agents.policy import DQNPolicy
from icsrl_mav.checkpoint import _sha256, load_checkpoint, read_header
from icsrl_mav.cli import main
from icsrl_mav.errors import CheckpointError
from icsrl_mav.methods import REPO_ROOT
from icsrl_mav.scenario import get_scenario

SHIPPED = REPO_ROOT / "policies" / "ics" / "static"
EXPERT = "nav"


@pytest.fixture
def policy(tmp_path: Path) -> Path:
    """A copy of the shipped ics/static policy (tensors included)."""
    folder = tmp_path / "policy"
    shutil.copytree(SHIPPED, folder, ignore=shutil.ignore_patterns("*.csv", "*.jsonl", "training_record.json"))
    return folder


def edit_meta(folder: Path, change: Callable[[dict], None]) -> None:
    path = folder / EXPERT / "checkpoint.json"
    document = json.loads(path.read_text())
    change(document)
    path.write_text(json.dumps(document))


def rewrite_tensors(folder: Path, change: Callable[[dict[str, torch.Tensor]], dict[str, torch.Tensor]]) -> None:
    """Replace the expert's tensors by ``change(tensors)`` and record the new file's sha256 (so that
    only the content check can refuse it)."""
    path = folder / EXPERT / "model.safetensors"
    save_file(change(load_file(str(path))), str(path), metadata={"format": "icsrl-checkpoint/1", "group": "model"})
    edit_meta(folder, lambda d: d["tensor_groups"]["model"].update(sha256=_sha256(path)))


def write(relative: str, data: bytes) -> Callable[[Path], None]:
    return lambda folder: (folder / relative).write_bytes(data)


def truncate(relative: str) -> Callable[[Path], None]:
    def apply(folder: Path) -> None:
        path = folder / relative
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])

    return apply


def nan_weight(tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    tensors["trunk.0.weight"][3, 5] = float("nan")
    return tensors


def other_digest(document: dict) -> None:
    document["scenario_digest"] = "0123456789abcdef"


def tensor_file(name: str) -> Callable[[Path], None]:
    return lambda folder: edit_meta(folder, lambda d: d["tensor_groups"]["model"].update(file=name))


def symlink_out(folder: Path) -> None:
    """The tensor file replaced by a symlink to an identical file outside the folder (same sha256)."""
    outside = folder.parent / "outside.safetensors"
    target = folder / EXPERT / "model.safetensors"
    shutil.copy(target, outside)
    target.unlink()
    target.symlink_to(outside)


def symlink_meta_out(relative: str) -> Callable[[Path], None]:
    """The JSON file replaced by a symlink to an identical file outside the folder."""

    def apply(folder: Path) -> None:
        outside = folder.parent / "outside.json"
        shutil.copy(folder / relative, outside)
        (folder / relative).unlink()
        (folder / relative).symlink_to(outside)

    return apply


CKPT = f"{EXPERT}/checkpoint.json"
BREAKAGES: dict[str, tuple[Callable[[Path], None], str, tuple[str, ...]]] = {
    # name: (how the copy is broken, the file the error must name, what else it must say)
    "meta []": (write(CKPT, b"[]"), CKPT, ("expected a JSON object", "list")),
    "meta null": (write(CKPT, b"null"), CKPT, ("expected a JSON object", "NoneType")),
    "meta invalid utf-8": (write(CKPT, b'{"format": "\xff\xfe"}'), CKPT, ("not UTF-8",)),
    "meta nested 100000 deep": (write(CKPT, b"[" * 100_000), CKPT, ("nested too deeply",)),
    "meta 5000-digit integer": (write(CKPT, b'{"seed": ' + b"9" * 5000 + b"}"), CKPT, ("unusable JSON",)),
    "meta truncated": (truncate(CKPT), CKPT, ("corrupt JSON",)),
    "meta empty": (write(CKPT, b""), CKPT, ("corrupt JSON",)),
    "meta deleted": (lambda f: (f / CKPT).unlink(), EXPERT, ("no checkpoint.json",)),
    "meta wrong format": (
        lambda f: edit_meta(f, lambda d: d.update(format="other/9")),
        CKPT,
        ("field 'format'", "other/9"),
    ),
    "meta seed not an integer": (lambda f: edit_meta(f, lambda d: d.update(seed="zero")), CKPT, ("'seed'",)),
    "meta layout a list": (
        lambda f: edit_meta(f, lambda d: d.update(observation_layout=[1])),
        CKPT,
        ("'observation_layout'",),
    ),
    "meta symlink out": (symlink_meta_out(CKPT), CKPT, ("resolves to", "outside")),
    "manifest symlink out": (symlink_meta_out("ensemble.json"), "ensemble.json", ("resolves to", "outside")),
    "manifest truncated": (truncate("ensemble.json"), "ensemble.json", ("corrupt JSON",)),
    "manifest experts []": (
        write("ensemble.json", json.dumps({"experts": [], "method": "ics"}).encode()),
        "ensemble.json",
        ("'experts'",),
    ),
    "manifest expert outside": (
        write("ensemble.json", json.dumps({"experts": ["../../x"], "method": "ics"}).encode()),
        "ensemble.json",
        ("experts[0]", "not a path inside"),
    ),
    "nan weight": (
        lambda f: rewrite_tensors(f, nan_weight),
        f"{EXPERT}/model.safetensors",
        ("'trunk.0.weight'", "non-finite"),
    ),
    "int8 tensors": (
        lambda f: rewrite_tensors(f, lambda t: {k: v.to(torch.int8) for k, v in t.items()}),
        f"{EXPERT}/model.safetensors",
        ("dtype 'I8'", "expected 'F32'"),
    ),
    "float64 tensors": (
        lambda f: rewrite_tensors(f, lambda t: {k: v.double() for k, v in t.items()}),
        f"{EXPERT}/model.safetensors",
        ("dtype 'F64'", "expected 'F32'"),
    ),
    "scenario digest changed": (
        lambda f: edit_meta(f, other_digest),
        CKPT,
        ("scenario_digest", "0123456789abcdef", "cd0243cc0666a3a2"),
    ),
    "hidden_sizes 16384x16384": (
        lambda f: edit_meta(f, lambda d: d["model_config"].update(hidden_sizes=[16384, 16384])),
        CKPT,
        ("model_config", "'trunk.0.weight' is (256, 42)", "(16384, 42)"),
    ),
    "hidden_sizes 1e9": (
        lambda f: edit_meta(f, lambda d: d["model_config"].update(hidden_sizes=[1e9])),
        CKPT,
        ("model_config.hidden_sizes[0]", "1000000000.0"),
    ),
    "hidden_sizes huge integer": (
        lambda f: edit_meta(f, lambda d: d["model_config"].update(hidden_sizes=[10**9])),
        CKPT,
        ("model_config.hidden_sizes[0]", "1000000000"),
    ),
    "obs_size a string": (
        lambda f: edit_meta(f, lambda d: d["model_config"].update(obs_size="42")),
        CKPT,
        ("model_config.obs_size",),
    ),
    "tensor file /etc/hostname": (tensor_file("/etc/hostname"), CKPT, ("tensor_groups.model.file", "/etc/hostname")),
    "tensor file ..": (tensor_file("../main/model.safetensors"), CKPT, ("tensor_groups.model.file", "..")),
    "tensor file symlink out": (symlink_out, CKPT, ("tensor_groups.model.file", "outside")),
    "tensor file missing": (
        lambda f: (f / EXPERT / "model.safetensors").unlink(),
        CKPT,
        ("tensor_groups.model.file", "missing"),
    ),
    "tensor file not safetensors": (
        write(f"{EXPERT}/model.safetensors", b"\x08\x00\x00\x00\x00\x00\x00\x00not json"),
        f"{EXPERT}/model.safetensors",
        ("header",),
    ),
}


@pytest.mark.parametrize("case", BREAKAGES)
def test_evaluate_refuses_a_broken_policy_naming_the_file_and_field(
    case: str, policy: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    breakage, bad_file, says = BREAKAGES[case]
    breakage(policy)
    opened: list[str] = []
    real_open = Path.open

    def spy_open(self: Path, *args: object, **kwargs: object) -> object:
        opened.append(str(self))
        return real_open(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(Path, "open", spy_open)
    rc = main(["evaluate", "--method", "ics", "--policy", str(policy), "--episodes", "1"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1, err
    assert str(policy / bad_file) in lines[0], lines[0]
    for text in says:
        assert text in lines[0], lines[0]
    assert not any(path.startswith("/etc") or "outside" in path for path in opened), opened


@pytest.mark.parametrize("case", ["hidden_sizes 16384x16384", "hidden_sizes 1e9", "int8 tensors", "tensor file .."])
def test_a_refused_checkpoint_builds_no_network(case: str, policy: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Sizes and dtypes are checked from the header before any network is allocated."""
    BREAKAGES[case][0](policy)
    built: list[tuple] = []
    real_init = DuelingQNetwork.__init__

    def counting_init(self: DuelingQNetwork, *args: object, **kwargs: object) -> None:
        built.append(args)
        real_init(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(DuelingQNetwork, "__init__", counting_init)
    with pytest.raises(CheckpointError, match=EXPERT):
        load_ensemble(policy, get_scenario("static"))
    # Experts listed before the broken one (none: nav is first) would be built; the broken one never is.
    assert built == [], built


def test_a_header_that_claims_more_bytes_than_the_file_holds_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "model.safetensors"
    save_file({"w": torch.zeros(4, 4)}, str(path))
    data = path.read_bytes()
    header_size = int.from_bytes(data[:8], "little")
    header = json.loads(data[8 : 8 + header_size])
    header["w"]["shape"] = [1_000_000_000, 4]  # 16 GB declared, 64 bytes stored
    text = json.dumps(header).encode()
    path.write_bytes(len(text).to_bytes(8, "little") + text + data[8 + header_size :])
    with pytest.raises(CheckpointError, match=r"tensor 'w': shape \[1000000000, 4\] needs 16000000000 bytes"):
        read_header(path)


def test_the_shipped_policies_still_load(policy: Path) -> None:
    """The checks refuse nothing that is intact: every shipped Q-network passes them."""
    for meta in (REPO_ROOT / "policies").rglob("checkpoint.json"):
        load_checkpoint(meta.parent)
    assert load_ensemble(policy, get_scenario("static")).names == ("nav", "main", "eva")


@pytest.mark.parametrize("case", ["hidden_sizes 16384x16384", "scenario digest changed", "tensor file /etc/hostname"])
def test_one_network_checkpoint_is_checked_as_an_ensemble_expert_is(case: str, tmp_path: Path) -> None:
    """``DQNPolicy.from_checkpoint`` (one Q-network, e.g. ``policies/ddqn/all``) runs the same checks."""
    folder = tmp_path / "ddqn"
    shutil.copytree(REPO_ROOT / "policies" / "ddqn" / "all", folder / EXPERT)
    BREAKAGES[case][0](folder)
    with pytest.raises(CheckpointError, match=str(folder / CKPT)):
        DQNPolicy.from_checkpoint(folder / EXPERT, get_scenario("static"))
