"""Evaluation sweeps on Ray: the harness's chunks as Ray tasks (``[ray]`` extra).

The local harness (:func:`~uav_subsume_env.evaluation.harness.evaluate`) splits the
seeds into chunks and hands each chunk to ``harness._chunk_worker`` in a process
pool. Here the *same* function runs as a Ray task per chunk (on this machine or
anywhere in a cluster) and the harness assembles the result as it always does, so
the metrics, ``summary.json``, the CSV files and the figures are those of a local run
with the same seeds, bit for bit (tested); the only difference is
``config["backend"] = "ray"`` and the wall time.

Ray is started on the fly (``ray.init(num_cpus=...)``, no dashboard) unless an
``address`` is given (an existing cluster: ``"auto"``, ``"ray://head:10001"``,
``"head:6379"``) or this process is already connected; :func:`evaluate_ray` shuts
down only what it started. Cluster nodes need ``uav_subsume_env`` installed (the
same ``pip install -e ".[ray]"``), or pass ``runtime_env={"py_modules": [...]}``.

Sweeps over scenarios x policies x seeds (:func:`sweep_ray`) submit every
combination's chunks at once, so the cluster sees all episodes together.

Ray is imported lazily; without it the functions raise a ``ValueError`` that says
how to install it.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from .harness import EvalSpec, EvaluationResult, _chunk_worker, evaluate

__all__ = [
    "BACKENDS",
    "RayChunkRunner",
    "cluster_cpus",
    "evaluate_ray",
    "import_ray",
    "init_ray",
    "sweep_ray",
]

#: Evaluation backends of the CLI: this machine's processes, or Ray tasks.
BACKENDS = ("local", "ray")


def import_ray() -> Any:
    """``import ray``, or a ``ValueError`` naming the extra to install."""
    try:
        import ray
    except ImportError:
        raise ValueError(
            "the Ray backend needs Ray: pip install -e '.[ray]' (or pip install "
            "'ray[rllib]')"
        ) from None
    return ray


def init_ray(
    address: str | None = None,
    num_cpus: int | None = None,
    runtime_env: Mapping[str, Any] | None = None,
) -> bool:
    """Connect to Ray unless already connected; True when this call connected.

    Args:
        address: an existing cluster (``"auto"``, ``"HOST:6379"``,
            ``"ray://HOST:10001"``); None starts a local Ray (or joins the one named
            by ``RAY_ADDRESS``).
        num_cpus: CPUs of a local Ray (default: all); not allowed with ``address``.
        runtime_env: Ray runtime environment for the job (e.g. ``py_modules``).

    Raises:
        ValueError: Ray missing, ``num_cpus`` with ``address``, or a bad value.
    """
    ray = import_ray()
    if num_cpus is not None and (int(num_cpus) != num_cpus or num_cpus < 1):
        raise ValueError(f"num_cpus must be an integer >= 1, got {num_cpus!r}")
    if ray.is_initialized():
        return False
    if address is not None and num_cpus is not None:
        raise ValueError(
            "num_cpus is for a local Ray; a cluster at an address has its own CPUs"
        )
    kwargs: dict[str, Any] = {"log_to_driver": True}
    if runtime_env:
        kwargs["runtime_env"] = dict(runtime_env)
    if address is not None:
        ray.init(address=str(address), **kwargs)
    else:
        ray.init(
            num_cpus=None if num_cpus is None else int(num_cpus),
            include_dashboard=False,
            **kwargs,
        )
    return True


def cluster_cpus() -> int:
    """CPUs of the connected Ray cluster (at least 1)."""
    ray = import_ray()
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


class _NullQueue:
    """Stands in for the progress queue when no progress is shown."""

    def put(self, msg: tuple) -> None:
        """Drop ``msg``."""


class RayChunkRunner:
    """Runs the harness's chunks as Ray tasks (``harness.evaluate(runner=...)``).

    Each chunk is one ``ray.remote(harness._chunk_worker)`` task of
    ``num_cpus_per_task`` CPUs; progress messages come back through a
    ``ray.util.queue.Queue`` (a zero-CPU actor) when the bar is on.

    Args:
        num_cpus_per_task: CPUs Ray reserves per chunk task.
        max_retries: Ray retries of a task whose worker died.
    """

    name = "ray"

    def __init__(self, num_cpus_per_task: float = 1.0, max_retries: int = 1) -> None:
        if not num_cpus_per_task > 0:
            raise ValueError(f"num_cpus_per_task must be > 0, got {num_cpus_per_task}")
        self.num_cpus_per_task = float(num_cpus_per_task)
        self.max_retries = int(max_retries)

    def __call__(
        self,
        spec: EvalSpec,
        chunks: Sequence[Sequence[int]],
        keep_records: bool,
        bar: Any,
        on_result: Any = None,
    ) -> dict[int, tuple]:
        """Fly ``chunks`` as Ray tasks; ``{chunk index: (metrics, records)}``;
        ``on_result(index, result)`` is called as each chunk arrives (the harness
        records it for ``--resume``)."""
        ray = import_ray()
        if not ray.is_initialized():
            init_ray()
        task = ray.remote(
            num_cpus=self.num_cpus_per_task, max_retries=self.max_retries
        )(_chunk_worker)
        queue: Any = _NullQueue()
        if getattr(bar, "enabled", False):
            from ray.util.queue import Queue

            queue = Queue(actor_options={"num_cpus": 0})
        refs = {
            task.remote(spec, list(ch), bool(keep_records), queue, i): i
            for i, ch in enumerate(chunks)
        }
        results: dict[int, tuple] = {}
        pending = list(refs)

        def drain() -> None:
            if isinstance(queue, _NullQueue):
                return
            while not queue.empty():
                bar.message(queue.get_nowait())

        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1, timeout=0.5)
                drain()
                for r in ready:
                    results[refs[r]] = ray.get(r)
                    if on_result is not None:
                        on_result(refs[r], results[refs[r]])
            drain()
        except BaseException:
            for r in pending:
                ray.cancel(r, force=True)
            raise
        finally:
            if not isinstance(queue, _NullQueue):
                queue.shutdown()
        return results


def evaluate_ray(
    scenario: str = "paper",
    policy: str = "baseline",
    episodes: int = 50,
    seed: int = 0,
    workers: int | None = None,
    address: str | None = None,
    num_cpus: int | None = None,
    runtime_env: Mapping[str, Any] | None = None,
    shutdown: bool | None = None,
    **kwargs: Any,
) -> EvaluationResult:
    """:func:`~uav_subsume_env.evaluation.evaluate` with the chunks as Ray tasks.

    Args:
        scenario, policy, episodes, seed: as for ``evaluate`` (episode i uses seed
            ``seed + i``).
        workers: chunks in flight (default: the cluster's CPUs); it sets the
            chunking exactly as ``evaluate``'s ``workers`` does.
        address: an existing Ray cluster; None: a local Ray (see :func:`init_ray`).
        num_cpus: CPUs of a local Ray started here (default: all).
        runtime_env: Ray runtime environment when this call connects.
        shutdown: disconnect at the end (default: when this call connected).
        **kwargs: more ``evaluate`` arguments (``overrides``, ``engine``,
            ``chunk_size``, ``record_every``, ``progress``, ``keep_records``, ...).

    Returns:
        The same :class:`EvaluationResult` as a local run, ``config["backend"] ==
        "ray"``.
    """
    ray = import_ray()
    started = init_ray(address, num_cpus, runtime_env)
    try:
        n = cluster_cpus() if workers is None else int(workers)
        return evaluate(
            scenario,
            policy,
            episodes,
            seed,
            workers=n,
            runner=RayChunkRunner(),
            **kwargs,
        )
    finally:
        if started if shutdown is None else shutdown:
            ray.shutdown()


def sweep_ray(
    scenarios: Iterable[str],
    policies: Iterable[str],
    episodes: int = 50,
    seed: int = 0,
    workers: int | None = None,
    address: str | None = None,
    num_cpus: int | None = None,
    runtime_env: Mapping[str, Any] | None = None,
    shutdown: bool | None = None,
    **kwargs: Any,
) -> dict[tuple[str, str], EvaluationResult]:
    """Every (scenario, policy) pair over the same seeds, all chunks in flight at once.

    One driver thread per pair runs ``evaluate`` with a :class:`RayChunkRunner`
    (progress bars off), so Ray schedules all pairs' chunks together.

    Returns:
        ``{(scenario, policy): EvaluationResult}`` in scenarios x policies order, each
        equal to the local ``evaluate(scenario, policy, episodes, seed, ...)``.
    """
    pairs = [(s, p) for s in scenarios for p in policies]
    if not pairs:
        raise ValueError("sweep_ray needs at least one scenario and one policy")
    ray = import_ray()
    started = init_ray(address, num_cpus, runtime_env)
    kwargs["progress"] = False
    try:
        n = cluster_cpus() if workers is None else int(workers)
        with ThreadPoolExecutor(len(pairs)) as pool:
            futs = {
                pair: pool.submit(
                    evaluate,
                    pair[0],
                    pair[1],
                    episodes,
                    seed,
                    workers=n,
                    runner=RayChunkRunner(),
                    **kwargs,
                )
                for pair in pairs
            }
            return {pair: f.result() for pair, f in futs.items()}
    finally:
        if started if shutdown is None else shutdown:
            ray.shutdown()
