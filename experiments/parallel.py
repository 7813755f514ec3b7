"""Independent tasks, run serially or on Ray, with results keyed by their parameters.

A task is a module-level function applied to one picklable payload; its result is a JSON-ready
dict. :class:`ResultStore` keeps one file per finished task (``KEY.json``, written atomically),
so a run that is interrupted — Ctrl-C, a crash, a lost cluster — resumes where it stopped:
:func:`run_tasks` skips every key already stored and never recomputes it.

Where tasks run (:func:`run_tasks`): ``workers=1`` runs them one after another in this
process, without importing Ray (debugging, machines without Ray); so does a single task when
neither ``workers`` nor a cluster is asked for. Otherwise on Ray: an existing
Ray session is used as it is (tests start one per module); else ``address`` (a flag) or
``$RAY_ADDRESS`` joins a cluster, and with neither Ray starts locally with ``workers`` CPUs
(default: all of this machine's cores). A worker process that dies (killed, out of memory) has
its task retried up to :data:`MAX_RETRIES` times by Ray; an exception raised *inside* a task is
not retried (it would fail again) and stops the run, with every finished result kept.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from t42_env.files import atomic_write, sweep_stale_temporaries

MAX_RETRIES = 3
"""Ray re-runs a task whose worker process died this many times before giving up."""

Task = Callable[[Any], dict[str, Any]]


def parameter_key(parameters: Mapping[str, Any]) -> str:
    """A stable hash (hex, 16 digits) of JSON-ready ``parameters``: floats rounded to 12
    digits, so 26·1e-3 and 0.026 are one key."""

    def canonical(v: Any) -> Any:
        if isinstance(v, float):
            return round(v, 12)
        if isinstance(v, Mapping):
            return {str(k): canonical(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [canonical(x) for x in v]
        return v

    text = json.dumps(canonical(parameters), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class ResultStore:
    """One JSON file per finished task in ``directory``: ``KEY.json`` holding the result."""

    def __init__(self, directory: str | os.PathLike[str]) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        sweep_stale_temporaries(self.directory, "*.json")  # a killed driver's half-written file

    def path(self, key: str) -> Path:
        return self.directory / f"{key}.json"

    def get(self, key: str) -> dict[str, Any] | None:
        """The stored result of ``key``; ``None`` if there is none or it is unreadable (then it
        is recomputed: a file is only ever written whole, so this means someone damaged it)."""
        try:
            return json.loads(self.path(key).read_text())
        except (OSError, ValueError):
            return None

    def put(self, key: str, result: Mapping[str, Any]) -> None:
        with atomic_write(self.path(key)) as tmp:
            tmp.write_text(json.dumps(result, indent=1, allow_nan=True))


def ray_module() -> Any:
    """``ray``, or a ``ValueError`` saying how to install it or run without it."""
    try:
        import ray
    except ImportError:
        raise ValueError("Ray is not installed: `pip install -e '.[ray]'` (included in "
                         "`bash scripts/bootstrap.sh`), or run serially with --workers 1"
                         ) from None
    return ray


@contextmanager
def ray_session(workers: int | None, address: str | None) -> Iterator[Any]:
    """The Ray module with a running session: an existing one as it is; else joined at
    ``address`` / ``$RAY_ADDRESS``, or started locally with ``workers`` CPUs (``None``: all
    cores). A session started here is shut down on exit."""
    ray = ray_module()
    if ray.is_initialized():
        yield ray
        return
    address = address or os.environ.get("RAY_ADDRESS") or None
    kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": True}
    if address is None:
        kwargs["num_cpus"] = workers or os.cpu_count() or 1
    try:
        ray.init(address=address, **kwargs)
    except ConnectionError as exc:
        raise ValueError(f"--address {address}: cannot join the Ray cluster ({exc})") from exc
    try:
        yield ray
    finally:
        ray.shutdown()


def run_tasks(
    fn: Task,
    payloads: Mapping[str, Any],
    store: ResultStore | None,
    *,
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    desc: str = "tasks",
    on_result: Callable[[str, dict[str, Any]], None] | None = None,
) -> dict[str, dict[str, Any]]:
    """``fn(payload)`` for every key of ``payloads`` not yet in ``store``, each result stored
    as it arrives; returns every key's result (stored and new), in the order of ``payloads``.
    ``store=None``: nothing is stored (the tasks keep their own record, e.g. model files).
    ``progress``: a bar on stderr counting tasks done / total, with an ETA. ``on_result``
    is called for each newly computed result."""
    from tqdm.auto import tqdm

    results = ({k: r for k in payloads if (r := store.get(k)) is not None}
               if store is not None else {})
    todo = [k for k in payloads if k not in results]
    bar = tqdm(total=len(payloads), initial=len(results), desc=desc, unit="task",
               disable=not progress, file=sys.stderr, dynamic_ncols=True)

    def finish(key: str, result: dict[str, Any]) -> None:
        if store is not None:
            store.put(key, result)
        results[key] = result
        if on_result is not None:
            on_result(key, result)
        bar.update()

    # One task and no cluster asked for: starting Ray would only cost seconds.
    alone = (len(todo) == 1 and workers is None and not address
             and not os.environ.get("RAY_ADDRESS"))
    try:
        if todo and (workers == 1 or alone):
            for key in todo:
                finish(key, fn(payloads[key]))
        elif todo:
            with ray_session(workers, address) as ray:
                remote = ray.remote(max_retries=MAX_RETRIES, num_cpus=1)(fn)
                pending = {remote.remote(payloads[k]): k for k in todo}
                while pending:
                    ready, _ = ray.wait(list(pending), num_returns=1)
                    for ref in ready:
                        finish(pending.pop(ref), ray.get(ref))
    finally:
        bar.close()
    return {k: results[k] for k in payloads}

