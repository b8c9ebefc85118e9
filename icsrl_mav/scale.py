"""Scale-out on Ray: the work units that already exist, run as Ray tasks on one machine or a cluster.

Three units, each the one a local run already has, so a run on Ray gives the same numbers:

- an **evaluation batch**: ``run_episodes(..., batches={b})``, worlds from ``SeedSequence([seed, b])``
  and the method seeded ``seed + b`` (``icsrl evaluate --ray``);
- a **report cell's batch**: the same batch of one (scenario, method) cell with the intent metrics
  of its method (``icsrl report --ray``; the task and its join sit beside the local run of the
  cells, in :mod:`icsrl_mav.report.run`);
- a **training run**: one (method, seed) of ``icsrl train`` (``--ray`` with ``--seeds``), which
  trains into a scratch folder on the worker and sends back the bytes of every file it wrote
  (safetensors + JSON, as :mod:`icsrl_mav.checkpoint` writes them), never a pickled policy.

The driver joins the results in task order (:func:`icsrl_mav.evaluate.merge_results`), so the
files written are those of a local run. A task whose worker dies (killed, out of memory, a node
lost) is run again, up to ``max_retries`` times; an error raised by the task itself is not retried.
Ray is imported only when a run asks for it; without it installed nothing else changes.
See docs/scale.md.
"""

from __future__ import annotations

import atexit
import hashlib
import json
import os
import shutil
import socket
import tempfile
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from icsrl_mav.errors import ClusterError, ConfigError, IcsrlError

INSTALL_HINT = "pip install 'icsrl-mav[ray]'"

RETRIES = 3
"""Times a task is run again after its worker died (Ray's ``max_retries``)."""


@dataclass(frozen=True)
class RayConfig:
    """Where the tasks run and how (``--ray`` maps onto ``address``)."""

    address: str = "local"
    """``local`` (a private Ray instance on this machine, stopped at the end), ``auto`` (the
    cluster this machine belongs to), or a cluster address: ``HOST:PORT`` of the head's GCS or
    ``ray://HOST:10001`` (Ray Client)."""
    max_retries: int = RETRIES
    """Runs of a task after its worker died."""
    num_cpus: int | None = None
    """``local`` only: worker slots (None: every core); one task takes one."""
    object_store_mb: int | None = None
    """``local`` only: object store size in MiB (None: Ray's default)."""
    cpus_per_task: float = 1.0
    """CPUs each task reserves: more than 1 runs fewer at once (training with ``torch_threads`` > 1,
    memory-heavy methods), so on a node of C CPUs at most C / cpus_per_task tasks run together."""

    def __post_init__(self) -> None:
        if not self.address.strip():
            raise ConfigError("--ray: give local, auto or a cluster address (HOST:PORT or ray://HOST:PORT)")
        if self.max_retries < 0:
            raise ConfigError(f"RayConfig: max_retries must be >= 0, got {self.max_retries}")
        if self.num_cpus is not None and self.num_cpus < 1:
            raise ConfigError(f"RayConfig: num_cpus must be >= 1, got {self.num_cpus}")
        if self.cpus_per_task <= 0:
            raise ConfigError(f"RayConfig: cpus_per_task must be > 0, got {self.cpus_per_task}")
        if self.address != "local" and (self.num_cpus is not None or self.object_store_mb is not None):
            raise ConfigError(f"RayConfig: num_cpus and object_store_mb apply to local only, not {self.address!r}")


def add_ray_argument(parser: Any, unit: str) -> None:
    """``--ray ADDRESS|auto|local``: run the ``unit`` tasks on Ray (default: the local process)."""
    parser.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help=f"run {unit} as Ray tasks: 'local' (a private Ray instance on this machine), 'auto' (the cluster "
        "this machine is part of) or the head's HOST:PORT / ray://HOST:10001; results and files are those of "
        f"a local run (needs {INSTALL_HINT}; docs/scale.md)",
    )


def import_ray() -> Any:
    """The ``ray`` module, or a :class:`ConfigError` saying how to install it."""
    try:
        import ray
    except ImportError:
        raise ConfigError(f"--ray needs Ray, which is not installed here: {INSTALL_HINT}") from None
    return ray


AUTH_HINT = (
    "a cluster with token authentication (Ray's default) also needs RAY_AUTH_MODE=token here and its "
    "token in ~/.ray/auth_token or RAY_AUTH_TOKEN"
)


@contextmanager
def ray_session(config: RayConfig) -> Iterator[Any]:
    """Connect to (or, for ``local``, start) Ray for the block; disconnect (or stop it) after.

    A process that is already connected (a program that called ``ray.init`` itself) keeps its
    connection: the tasks run there and it stays open.
    """
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    if config.address != "local":
        _check_reachable(config.address)
    kwargs: dict[str, Any] = {"logging_level": "WARNING"}
    if config.address == "local":
        kwargs.update(include_dashboard=False, num_cpus=config.num_cpus)
        if config.object_store_mb is not None:
            kwargs["object_store_memory"] = config.object_store_mb * 1024 * 1024
    try:
        ray.init(address=config.address, **kwargs)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        cause = f": {exc.__cause__}" if exc.__cause__ else ""
        hint = f"; {AUTH_HINT}" if config.address != "local" and "RAY_AUTH_MODE" not in os.environ else ""
        raise ClusterError(f"--ray {config.address}: cannot connect to Ray ({exc}{cause}){hint}") from None
    try:
        yield ray
    finally:
        ray.shutdown()


def _check_reachable(address: str) -> None:
    """Fail at once, not after Ray's minutes of retries, where nothing listens at the cluster address."""
    target = address.removeprefix("ray://")
    if address == "auto":  # where Ray would look: RAY_ADDRESS, else the last cluster started here
        try:
            from ray._private.services import canonicalize_bootstrap_address

            target = canonicalize_bootstrap_address("auto") or ""
        except Exception:  # a private helper: if it moved or fails, let ray.init report
            return
    host, sep, port = target.rpartition(":")
    if not sep or not port.isdigit():
        return  # not HOST:PORT; ray.init says what is wrong with it
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=10).close()
    except OSError as exc:
        raise ClusterError(
            f"--ray {address}: nothing answers at {host}:{port} ({exc}); start the cluster "
            "(`ray start --head`) or check the address"
        ) from None


def run_tasks(
    ray: Any,
    function: Callable[..., Any],
    calls: Sequence[tuple[Any, ...]],
    config: RayConfig,
    *,
    progress: bool,
    desc: str,
    on_ready: Callable[[int, Any], None] | None = None,
) -> list[Any]:
    """``function(*call)`` for every call as Ray tasks (``config``: CPUs and retries); the results in call order.

    A bar counts finished tasks; ``on_ready(i, result)`` is called in call order, as soon as call
    ``i`` and every call before it have finished. An :class:`IcsrlError` raised by a task is raised
    here as it is; a task lost beyond its retries raises :class:`ClusterError`.
    """
    from tqdm import tqdm

    options = {"num_cpus": config.cpus_per_task, "max_retries": config.max_retries, "retry_exceptions": False}
    remote = ray.remote(**options)(function)
    refs = [remote.remote(*call) for call in calls]
    index = {ref: i for i, ref in enumerate(refs)}
    results: dict[int, Any] = {}
    next_ready = 0
    bar = tqdm(total=len(refs), desc=desc, unit="task", disable=not progress)
    pending = list(refs)
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            if pending:  # whatever else has finished meanwhile
                more, pending = ray.wait(pending, num_returns=len(pending), timeout=0)
                done += more
            for ref in done:
                results[index[ref]] = _get(ray, ref)
            bar.update(len(done))
            while next_ready in results:
                if on_ready is not None:
                    on_ready(next_ready, results[next_ready])
                next_ready += 1
    finally:
        bar.close()
        for ref in pending:
            ray.cancel(ref)
    return [results[i] for i in range(len(refs))]


def _get(ray: Any, ref: Any) -> Any:
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        if isinstance(exc.cause, IcsrlError):
            raise exc.cause from None
        raise
    except ray.exceptions.RayError as exc:
        raise ClusterError(f"a Ray task was lost: {type(exc).__name__}: {exc}") from None


# --- folders as bytes: policies out to the workers, training artefacts back -----------------------


def pack_folder(folder: str | Path) -> dict[str, bytes]:
    """Every regular file under ``folder`` by its relative POSIX path (sorted)."""
    root = Path(folder)
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def unpack_folder(files: dict[str, bytes], folder: str | Path) -> Path:
    """Write ``files`` (as :func:`pack_folder` gives them) under ``folder``; refuse paths leaving it."""
    root = Path(folder)
    for name, data in files.items():
        path = root / name
        if Path(name).is_absolute() or ".." in Path(name).parts:
            raise ClusterError(f"refusing to write {name!r}: not a path inside {root}")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    return root


_UNPACKED: dict[str, Path] = {}
"""Per worker process: policy folders already unpacked, by content digest."""


def _policy_folder(files: dict[str, bytes] | None, name: str) -> Path | None:
    """The shipped policy folder on this worker (unpacked once per process, under the folder's own
    name), None for the default."""
    if files is None:
        return None
    digest = hashlib.sha256(b"".join(k.encode() + b"\0" + data for k, data in files.items())).hexdigest()
    if digest not in _UNPACKED:
        scratch = Path(tempfile.mkdtemp(prefix="icsrl-policy-"))
        atexit.register(shutil.rmtree, scratch, True)
        _UNPACKED[digest] = unpack_folder(files, scratch / (Path(name).name or "policy"))
    return _UNPACKED[digest]


# --- the tasks ---------------------------------------------------------------------------------------


def _evaluation_batch(
    method: str, policy: dict[str, bytes] | None, policy_name: str, config: Any, episodes: int, seed: int, batch: int
) -> Any:
    from icsrl_mav.evaluate import run_episodes
    from icsrl_mav.methods import get_method

    folder = _policy_folder(policy, policy_name)
    try:
        return run_episodes(get_method(method).builder(folder), config, episodes, seed, batches={batch})
    except IcsrlError as exc:  # name the user's folder, not this worker's copy of it
        if folder is None or str(folder) not in str(exc):
            raise
        raise type(exc)(str(exc).replace(str(folder), policy_name)) from None


def _training_run(train_run: Callable[[Any, Path], Any], train: Any) -> dict[str, bytes]:
    """``train_run(train, folder)`` into a scratch folder on the worker; every file it wrote, as bytes."""
    scratch = Path(tempfile.mkdtemp(prefix="icsrl-train-"))
    try:
        train_run(train, scratch / "out")
        return pack_folder(scratch / "out")
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


# --- what the commands call --------------------------------------------------------------------------


def batch_count(episodes: int) -> int:
    from icsrl_mav.evaluate import EVAL_BATCH

    return -(-episodes // EVAL_BATCH)


def evaluate_on_ray(
    ray_config: RayConfig,
    method: str,
    policy_dir: str | Path | None,
    config: Any,
    episodes: int,
    seed: int,
    *,
    progress: bool = True,
) -> Any:
    """``run_episodes`` of ``method`` on ``config`` with one Ray task per batch: the same
    :class:`~icsrl_mav.evaluate.EvaluationResult` (up to the decision timing) as a local run.

    ``policy_dir`` (a learned method's checkpoint folder) travels to the workers as bytes, so it
    need not exist on them; the default (shipped) policy must be installed on every node.
    """
    from icsrl_mav.evaluate import merge_results
    from icsrl_mav.methods import get_method

    get_method(method).builder(policy_dir)  # fail here, before any task, if it cannot be built
    with ray_session(ray_config) as ray:
        policy = ray.put(pack_folder(policy_dir)) if policy_dir is not None else None
        calls = [(method, policy, str(policy_dir), config, episodes, seed, b) for b in range(batch_count(episodes))]
        parts = run_tasks(ray, _evaluation_batch, calls, ray_config, progress=progress, desc="batches")
    return merge_results(parts)


def train_on_ray(
    ray_config: RayConfig,
    runs: Sequence[Any],
    outs: Sequence[Path],
    train_run: Callable[[Any, Path], Any],
    *,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Every :class:`~icsrl_mav.commands.train.TrainRun` as a Ray task, trained by ``train_run(run, folder)``
    (:func:`icsrl_mav.commands.train.train_run`, passed in: this module imports no command); run ``i``'s
    files are written under ``outs[i]`` as it finishes (the files a local run writes there). Returns the
    training records."""
    if len(runs) != len(outs):
        raise ValueError(f"train_on_ray: {len(runs)} runs but {len(outs)} output folders")

    def write(i: int, files: dict[str, bytes]) -> None:
        unpack_folder(files, outs[i])

    with ray_session(ray_config) as ray:
        calls = [(train_run, train) for train in runs]
        run_tasks(ray, _training_run, calls, ray_config, progress=progress, desc="runs", on_ready=write)
    return [json.loads((out / "training_record.json").read_text()) for out in outs]
